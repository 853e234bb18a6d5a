"""Imported first by the planner workers' fork server (:mod:`.forkserver`), and only there:
the server ends as soon as its owner is gone, even in the middle of its imports.

multiprocessing's fork server notices its owner's exit only in its serving loop, after
its preloaded imports (~5 s of torch, numba and the planning core on a busy machine); an
owner stopped by a signal during its own start-up would leave it behind until then. A
daemon thread here looks every :data:`POLL` s whether the server was re-parented (its
owner, which started it, has exited) and ends the process at once. Forked workers do not
inherit the thread; they watch the owner themselves
(:func:`~urplanner_core.lifetime.exit_with_parent`).
"""

from __future__ import annotations

import os
import threading
import time

#: Seconds between two looks at the owner.
POLL = 0.1


def _watch(owner: int) -> None:
    while os.getppid() == owner:
        time.sleep(POLL)
    os._exit(0)  # nothing to clean up: the server has forked nothing it must wait for


threading.Thread(target=_watch, args=(os.getppid(),), name="owner_watch", daemon=True).start()
