"""Child processes that end with their parent (no orphan keeps training or planning).

A child started with :data:`PARENT_ENV` set to its parent's pid (:func:`child_env`) calls
:func:`exit_with_parent` early: a daemon thread then looks every ``poll`` s whether the
parent is still there and, once it is gone (killed with SIGKILL, or forced out by its
shutdown deadline, so it could not end the child itself), stops this process: SIGTERM to
itself first (the normal stop path, e.g. the trainer's), ``os._exit`` after ``grace`` s.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Mapping

#: Environment variable holding the pid of the parent a child must not outlive.
PARENT_ENV = "URPLANNER_PARENT_PID"


def child_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this environment) with :data:`PARENT_ENV` set to this process."""
    env = dict(os.environ if base is None else base)
    env[PARENT_ENV] = str(os.getpid())
    return env


def exit_with_parent(
    parent: int | None = None, poll: float = 0.5, grace: float = 10.0
) -> threading.Thread | None:
    """Watch ``parent`` (default: :data:`PARENT_ENV`, else nothing is watched) from a
    daemon thread and stop this process once it is gone; returns the thread.

    ``parent`` is this process's parent or an ancestor (a fork server's owner: the fork
    server is the parent). This process also stops once it is re-parented, i.e. once its
    parent at the call has exited, so a pid reused after the exit is not mistaken for it.
    """
    if parent is None:
        value = os.environ.get(PARENT_ENV, "")
        if not value.isdigit():
            return None
        parent = int(value)
    direct = os.getppid()

    def watch() -> None:
        while _alive(parent) and os.getppid() == direct:
            time.sleep(poll)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace)
        os._exit(1)

    thread = threading.Thread(target=watch, name="exit_with_parent", daemon=True)
    thread.start()
    return thread


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
