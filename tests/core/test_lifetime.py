"""Children that must not outlive their parent (training jobs, planner workers): once the
parent is killed with SIGKILL (it cannot end them itself), they stop on their own."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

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


def _kill_then_wait_gone(owner: subprocess.Popen, pid: int, what: str) -> None:
    """SIGKILL ``owner``, reap it, then wait (a minute at most) until ``pid`` is gone."""
    owner.send_signal(signal.SIGKILL)
    owner.wait(30)
    end = time.monotonic() + 60.0
    while not _gone(pid):
        assert time.monotonic() < end, what
        time.sleep(0.05)


def _kill_session(proc: subprocess.Popen) -> None:
    """SIGKILL whatever is left of ``proc``'s session."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _env_with_path(folder: Path) -> dict[str, str]:
    """This environment with ``folder`` first on PYTHONPATH."""
    path = os.pathsep.join(filter(None, [str(folder), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path}


def test_a_child_ends_when_its_parent_is_killed():
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        child = int(parent.stdout.readline())
        assert not _gone(child)
        _kill_then_wait_gone(parent, child, "the child outlived its parent")
    finally:
        _kill_session(parent)


def test_child_env_names_this_process_and_nothing_is_watched_without_it(monkeypatch):
    assert child_env({"A": "1"}) == {"A": "1", PARENT_ENV: str(os.getpid())}
    monkeypatch.delenv(PARENT_ENV, raising=False)
    assert exit_with_parent() is None
    monkeypatch.setenv(PARENT_ENV, "not a pid")
    assert exit_with_parent() is None


GRANDCHILD = (
    "import sys, time; from urplanner_core.lifetime import exit_with_parent; "
    "exit_with_parent(int(sys.argv[1]), poll=0.05); print('watching', flush=True); "
    "time.sleep(600)"
)
MIDDLE = (
    "import subprocess, sys, time; "
    f"p = subprocess.Popen([sys.executable, '-c', {GRANDCHILD!r}, sys.argv[1]]); "
    "print(p.pid, flush=True); time.sleep(600)"
)
OWNER = (
    "import os, subprocess, sys, time; "
    f"p = subprocess.Popen([sys.executable, '-c', {MIDDLE!r}, str(os.getpid())], "
    "stdout=subprocess.PIPE, text=True); "
    "print(p.pid, p.stdout.readline().strip(), flush=True); time.sleep(600)"
)


def test_a_process_watching_an_ancestor_ends_when_that_ancestor_is_killed():
    """A planner worker is forked by the fork server and watches the server's owner: it
    ends when the owner is killed although its own parent still runs."""
    owner = subprocess.Popen(
        [sys.executable, "-c", OWNER], stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        middle, child = (int(v) for v in owner.stdout.readline().split())
        assert not _gone(child)
        _kill_then_wait_gone(owner, child, "the process outlived the ancestor it watches")
        assert not _gone(middle)  # it watched the owner, not its parent
    finally:
        _kill_session(owner)


def test_the_fork_server_ends_with_its_owner_in_the_middle_of_its_imports(tmp_path):
    """The owner is killed while the fork server imports what it preloads (here a module
    that blocks for 10 minutes): the server ends at once instead of after the import."""
    marker = tmp_path / "importing"
    (tmp_path / "blocking_import.py").write_text(
        f"import os, time\nopen({str(marker)!r}, 'w').write(str(os.getpid()))\ntime.sleep(600)\n"
    )
    script = (
        "import time\n"
        "from urplanner_core.execution import forkserver\n"
        "forkserver.PRELOAD = (forkserver.PRELOAD[0], 'blocking_import')\n"
        "assert forkserver.prestart()\n"
        "time.sleep(600)\n"
    )
    # The server imports from PYTHONPATH (Python 3.11's fork server ignores the owner's
    # sys.path).
    owner = subprocess.Popen(
        [sys.executable, "-c", script], env=_env_with_path(tmp_path), start_new_session=True
    )
    try:
        end = time.monotonic() + 120.0
        while not (marker.exists() and marker.read_text()):
            assert time.monotonic() < end and owner.poll() is None, "the server never started"
            time.sleep(0.05)
        server = int(marker.read_text())
        assert server != owner.pid and not _gone(server)
        _kill_then_wait_gone(owner, server, "the fork server outlived its owner")
    finally:
        _kill_session(owner)


def test_a_module_run_with_dash_m_that_prestarts_the_server_starts_its_workers(tmp_path):
    """``python -m urplanner_ros.planner_server`` runs the node's module as ``__main__``,
    which a worker imports again before multiprocessing sets its parent: the module's
    ``prestart()`` must start nothing there, and the worker must run."""
    (tmp_path / "prestarting_node.py").write_text(
        "from urplanner_core.execution import forkserver\n"
        "forkserver.prestart()\n"
        "if __name__ == '__main__':\n"
        "    import os\n"
        "    ctx = forkserver.context()\n"
        "    worker = ctx.Process(target=os.getpid)\n"
        "    worker.start()\n"
        "    worker.join(120)\n"
        "    print('worker exit', worker.exitcode, flush=True)\n"
    )
    done = subprocess.run(
        [sys.executable, "-m", "prestarting_node"],
        env=_env_with_path(tmp_path),
        capture_output=True,
        text=True,
        timeout=300,
        start_new_session=True,
    )
    assert done.returncode == 0, done.stderr
    assert "worker exit 0" in done.stdout, done.stderr
