"""Children that must not outlive their parent (training jobs, planner workers): once the
parent is killed with SIGKILL (it cannot end them itself), they stop on their own."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from urplanner_core.lifetime import PARENT_ENV, child_env, exit_with_parent

CHILD = (
    "import time; from urplanner_core.lifetime import exit_with_parent; "
    "exit_with_parent(poll=0.05); print('watching', flush=True); time.sleep(600)"
)
PARENT = (
    "import subprocess, sys, time; from urplanner_core.lifetime import child_env; "
    f"p = subprocess.Popen([sys.executable, '-c', {CHILD!r}], env=child_env()); "
    "print(p.pid, flush=True); time.sleep(600)"
)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def test_a_child_ends_when_its_parent_is_killed():
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(30)
        end = time.monotonic() + 60.0
        while not _gone(child):
            assert time.monotonic() < end, "the child outlived its parent"
            time.sleep(0.05)
    finally:
        try:
            os.killpg(parent.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_child_env_names_this_process_and_nothing_is_watched_without_it(monkeypatch):
    assert child_env({"A": "1"}) == {"A": "1", PARENT_ENV: str(os.getpid())}
    monkeypatch.delenv(PARENT_ENV, raising=False)
    assert exit_with_parent() is None
    monkeypatch.setenv(PARENT_ENV, "not a pid")
    assert exit_with_parent() is None
