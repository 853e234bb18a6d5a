"""Training jobs and library builds: one job interface, progress per job, resume of a
stopped job or build without retraining finished sub-policies, a job's identity (a changed
scene or option trains in a fresh folder, a folder of other settings is refused), stopping
a child (SIGTERM, SIGKILL after the grace, and when the caller's thread is interrupted),
names checked before any job starts, a torn manifest rewritten by a rebuild, and the same
manifest from the local and (when installed) the Ray backend. The runs are tiny (a few
episodes of 20 steps); the stop tests use children that only sleep."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import torch
import yaml

from urplanner_core.library.build import build_jobs, build_library, load_workcell
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.training.jobs import (
    DONE_FILE,
    LOCK_FILE,
    JobError,
    JobLocked,
    JobStopped,
    TrainJob,
    run_job,
    run_jobs,
)

TINY = (
    "--critics", "1", "--max-steps", "20", "--set", "hidden=[16]", "--set", "warmup_steps=10",
    "--set", "batch_size=8", "--checkpoint-every", "1", "--threads", "1",
)  # fmt: skip
DEFAULT = Path(__file__).resolve().parents[2] / "models" / "scenes" / "default.yaml"
#: Bound (s) on any wait for a child process to appear or to end.
BOUND = 60.0


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def _until(condition, what: str, bound: float = BOUND) -> None:
    deadline = time.monotonic() + bound
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {bound:g} s"
        time.sleep(0.02)


def _child_pid(out: Path) -> int:
    """The pid run_job wrote into the job's lock file (waits for it)."""
    lock = out / LOCK_FILE
    _until(lambda: lock.exists() and lock.read_text().strip(), "the child's pid")
    return int(lock.read_text())


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


class _Sleeper(TrainJob):
    """A job whose child only sleeps (``ignore_term``: it ignores SIGTERM)."""

    ignore_term = False

    def command(self, restart: bool = False) -> list[str]:
        ignore = "signal.signal(signal.SIGTERM, signal.SIG_IGN); " if self.ignore_term else ""
        code = f"import signal, time; {ignore}print('ready', flush=True); time.sleep(300)"
        return [sys.executable, "-c", code]


class _Stubborn(_Sleeper):
    ignore_term = True


@pytest.mark.slow
def test_job_stops_resumes_and_is_not_retrained(tmp_path):
    out = tmp_path / "run"
    job = TrainJob("a", DEFAULT, out, ("--episodes", "30", *TINY))
    stop = threading.Event()
    seen: list[tuple[str, int, int]] = []

    def progress(j: TrainJob, done: int, total: int) -> None:
        seen.append((j.name, done, total))
        if done >= 2:
            stop.set()

    with pytest.raises(JobStopped, match="job a: stopped .* run it again to resume"):
        run_jobs([job], progress=progress, poll_s=0.05, stop=stop)
    assert not job.done and job.recorded() == {"status": "running", "identity": job.identity}
    before = _rows(out)
    assert 2 <= len(before) < 30 and seen[-1][2] == 30
    kept = torch.load(out / "checkpoint.pt", weights_only=True)["episode"]
    # Run again: it resumes from the checkpoint, to the metrics of an uninterrupted run.
    assert "--resume" in job.command()
    (result,) = run_jobs([job])
    assert result.trained and result.policy == out / "policy.pt" and job.done
    after = _rows(out)
    assert [r["episode"] for r in after] == list(range(1, 31))
    assert after[:kept] == before[:kept]
    # Done: a second call trains nothing (the checkpoint is untouched).
    stamp = (out / "checkpoint.pt").stat().st_mtime_ns
    (again,) = run_jobs([job])
    assert not again.trained and (out / "checkpoint.pt").stat().st_mtime_ns == stamp
    # The same folder with other options: refused, nothing changed, never shipped.
    other = TrainJob("a", DEFAULT, out, ("--episodes", "31", *TINY))
    assert not other.done and other.identity != job.identity
    metrics = (out / "metrics.jsonl").read_bytes()
    with pytest.raises(JobError, match="holds a run of other settings .* fresh folder"):
        run_job(other)
    assert (out / "metrics.jsonl").read_bytes() == metrics and job.done


def test_identity_covers_scene_options_and_init_from_file(tmp_path):
    scene = tmp_path / "scene.yaml"
    scene.write_text(DEFAULT.read_text())
    base = TrainJob("a", scene, tmp_path / "run", ("--episodes", "2"))
    assert TrainJob("a", scene, tmp_path / "elsewhere", ("--episodes", "2")).identity == (
        base.identity
    )
    assert TrainJob("a", scene, tmp_path / "run", ("--episodes", "3")).identity != base.identity
    # A deadline is when, not what: the same run, resumed by a rerun with another deadline;
    # its child is told it on the command line.
    due = TrainJob("a", scene, tmp_path / "run", ("--episodes", "2"), validate_by=1.5e9)
    assert due.identity == base.identity
    assert due.command()[-2:] == ["--validate-by", "1500000000.000"]
    assert "--validate-by" not in base.command()
    data = yaml.safe_load(DEFAULT.read_text())
    data["obstacles"][0]["center"][0] += 0.01
    moved = tmp_path / "moved.yaml"
    moved.write_text(yaml.safe_dump(data))
    assert TrainJob("a", moved, tmp_path / "run", ("--episodes", "2")).identity != base.identity
    # A comment changes nothing that shapes the run.
    scene.write_text("# a comment\n" + DEFAULT.read_text())
    assert TrainJob("a", scene, tmp_path / "run", ("--episodes", "2")).identity == base.identity
    weights = tmp_path / "base.pt"
    weights.write_bytes(b"one")
    first = TrainJob("a", scene, tmp_path / "run", ("--init-from", str(weights))).identity
    weights.write_bytes(b"two")
    second = TrainJob("a", scene, tmp_path / "run", ("--init-from", str(weights))).identity
    assert first != second


@pytest.mark.slow
def test_failing_jobs_name_themselves(tmp_path):
    missing = TrainJob("broken", tmp_path / "missing.yaml", tmp_path / "run", ("--episodes", "1"))
    with pytest.raises(JobError, match="job broken: its scene does not load"):
        run_jobs([missing])
    assert not (tmp_path / "run").exists()  # refused before anything was written
    bad = TrainJob("bad", DEFAULT, tmp_path / "run2", ("--episodes", "1", "--critics", "0"))
    with pytest.raises(JobError, match="job bad: urplanner train exited 2"):
        run_jobs([bad])
    assert not bad.done


@pytest.mark.slow
def test_stop_terminates_the_child_and_kills_one_that_ignores_sigterm(tmp_path):
    # A child that ignores SIGTERM ends only through the SIGKILL after the grace.
    for cls, grace in ((_Sleeper, 5.0), (_Stubborn, 0.3)):
        out = tmp_path / cls.__name__
        job = cls("sleeper", DEFAULT, out)
        stop = threading.Event()
        errors: list[BaseException] = []

        def target(job=job, stop=stop, grace=grace, errors=errors) -> None:
            try:
                run_job(job, stop, grace)
            except BaseException as exc:  # noqa: BLE001 - the test inspects it
                errors.append(exc)

        thread = threading.Thread(target=target)
        thread.start()
        pid = _child_pid(out)
        _until(lambda out=out: "ready" in (out / "job.log").read_text(), "the child")
        stop.set()
        thread.join(BOUND)
        assert not thread.is_alive() and _gone(pid)
        assert len(errors) == 1 and isinstance(errors[0], JobStopped), errors
        # The lock is free again, and the job resumes on the next run.
        lock = os.open(out / LOCK_FILE, os.O_RDWR)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(lock)
        assert job.recorded()["status"] == "running"


@pytest.mark.slow
def test_an_interrupted_caller_ends_its_children(tmp_path):
    """SIGINT to a process that runs jobs (not to its children): the KeyboardInterrupt
    stops the children before the thread pool joins them, so the process ends at once."""
    script = tmp_path / "runner.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys
            from pathlib import Path
            sys.path.insert(0, {str(Path(__file__).parent)!r})
            from test_jobs import _Sleeper
            from urplanner_core.training.jobs import run_jobs
            run_jobs([_Sleeper("s", Path(sys.argv[1]), Path(sys.argv[2]))], poll_s=0.05)
            """
        )
    )
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, str(script), str(DEFAULT), str(out)])
    try:
        pid = _child_pid(out)
        _until(lambda: "ready" in (out / "job.log").read_text(), "the child")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(BOUND) != 0
        _until(lambda: _gone(pid), "the child's end")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_a_restart_overwrites_only_its_own_run(tmp_path):
    class Recorder(TrainJob):
        restarts: list[bool] = []

        def command(self, restart: bool = False) -> list[str]:
            self.restarts.append(restart)
            return [sys.executable, "-c", "pass"]

    out = tmp_path / "run"
    job = Recorder("r", DEFAULT, out)
    assert "--overwrite" in TrainJob("r", DEFAULT, out).command(restart=True)
    run_job(job)  # a fresh folder: no restart
    (out / DONE_FILE).write_text(json.dumps({"status": "running", "identity": job.identity}))
    Recorder.restarts.clear()
    run_job(Recorder("r", DEFAULT, out))  # killed before its first checkpoint: restart
    assert Recorder.restarts == [True] and TrainJob("r", DEFAULT, out).done


def _workcell(tmp_path: Path, **changes) -> Path:
    target = {"center": [0.55, 0.0, 0.22], "size": [0.2, 0.2, 0.0], "orientation": [1, 0, 0, 0]}
    data = {
        "name": "cell",
        "scene": str(DEFAULT),
        "train": ["--episodes", "2", *TINY],
        "regions": [
            {
                "name": "a",
                "volume": {"center": [0.0, 0.6, 0.2], "size": [0.1] * 3},
                "target": target,
            },
            {
                "name": "b",
                "volume": {"center": [0.0, -0.6, 0.2], "size": [0.1] * 3},
                "target": target,
            },
        ],
    }
    data.update(changes)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A two-region library built on local processes."""
    tmp = tmp_path_factory.mktemp("build")
    workcell = load_workcell(_workcell(tmp))
    library = build_library(workcell, tmp / "lib")
    return workcell, library


@pytest.mark.slow
def test_build_and_resume_of_a_killed_build(built, tmp_path):
    workcell, library = built
    assert library.names() == ["cell_a", "cell_b"]
    a, b = library.entries
    assert "b_volume" in a.scene.obstacles.names and "a_volume" not in a.scene.obstacles.names
    root = tmp_path / "lib"
    shutil.copytree(library.root, root)
    manifest = (root / "library.yaml").read_text()
    (job_a, _), (job_b, _) = build_jobs(workcell, root)
    assert job_a.out.parent.name == job_a.identity[:16] and job_a.done and job_b.done
    log_a = (job_a.out / "job.log").read_text()
    # Killed while b was running: b has a checkpoint and a "running" record, a is done.
    (job_b.out / DONE_FILE).write_text(
        json.dumps({"status": "running", "identity": job_b.identity})
    )
    again = build_library(workcell, root)
    assert (job_a.out / "job.log").read_text() == log_a  # a was not run again
    assert job_b.done
    assert (root / "library.yaml").read_text() == manifest
    assert PolicyLibrary.load(root).names() == again.names()


@pytest.mark.slow
def test_a_rebuild_rewrites_a_torn_manifest(built, tmp_path):
    workcell, library = built
    root = tmp_path / "lib"
    shutil.copytree(library.root, root)
    manifest = (root / "library.yaml").read_text()
    torn = manifest[: manifest.index("scene_hash", manifest.index("name: cell_b")) + 20]
    (root / "library.yaml").write_text(torn)
    with pytest.raises(LibraryError):
        PolicyLibrary.load(root)
    logs = {p: p.read_text() for p in (root / "build").rglob("job.log")}
    notes: list[str] = []
    rebuilt = build_library(workcell, root, note=notes.append)
    assert rebuilt.names() == ["cell_a", "cell_b"] and PolicyLibrary.load(root).names()
    assert (root / "library.yaml").read_text() == manifest
    assert (root / "library.yaml.corrupt").read_text() == torn  # nothing lost
    assert len(notes) == 1 and "library.yaml.corrupt" in notes[0]
    assert {p: p.read_text() for p in logs} == logs  # nothing retrained


@pytest.mark.slow
def test_changed_volume_or_options_train_fresh_jobs(built, tmp_path):
    workcell, library = built
    root = tmp_path / "lib"
    shutil.copytree(library.root, root)
    old_a, old_b = (job for job, _ in build_jobs(workcell, root))
    log_a = (old_a.out / "job.log").read_text()
    # Region a's volume moves: only cell_b (which has a's volume as an obstacle) changes.
    data = yaml.safe_load(_workcell(tmp_path).read_text())
    data["regions"][0]["volume"]["center"] = [0.0, 0.65, 0.2]
    (tmp_path / "cell.yaml").write_text(yaml.safe_dump(data))
    moved = load_workcell(tmp_path / "cell.yaml")
    new_a, new_b = (job for job, _ in build_jobs(moved, root))
    assert new_a.out == old_a.out and new_b.out != old_b.out
    rebuilt = build_library(moved, root)
    assert (old_a.out / "job.log").read_text() == log_a  # a was not retrained
    assert new_b.done and old_b.done  # the old run stays as it was
    entry_b = next(e for e in rebuilt.entries if e.name == "cell_b")
    volume = entry_b.scene.obstacles.names.index("a_volume")
    assert entry_b.scene.obstacles.world_T_box[volume][1, 3] == pytest.approx(0.65)
    assert (root / "cell_b.pt").read_bytes() == new_b.policy.read_bytes()
    # Other train options: both jobs train again, in fresh folders, and ship the new runs.
    data["train"] = ["--episodes", "3", *TINY]
    (tmp_path / "cell.yaml").write_text(yaml.safe_dump(data))
    longer = load_workcell(tmp_path / "cell.yaml")
    rebuilt = build_library(longer, root)
    for job, _ in build_jobs(longer, root):
        assert job.done and len(_rows(job.out)) == 3
        assert (root / f"{job.name}.pt").read_bytes() == job.policy.read_bytes()
    assert PolicyLibrary.load(root).names() == ["cell_a", "cell_b"]


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"name": "../../../escape"}, "key 'name': '../../../escape' is not a plain name"),
        ({"regions": [{"name": "a/b"}]}, r"regions\[0\]: 'name' 'a/b' is not a plain name"),
        ({"regions": [{"name": "../../../escape"}]}, "'../../../escape' is not a plain name"),
        ({"regions": [{"name": "x" * 96}]}, "its sub-policy name .* at most 100 characters"),
    ],
)
def test_bad_names_are_refused_before_any_job(tmp_path, changes, match):
    path = _workcell(tmp_path)
    data = yaml.safe_load(path.read_text())
    for key, value in changes.items():
        if key == "regions":
            data["regions"][0].update(value[0])
        else:
            data[key] = value
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(LibraryError, match=match):
        load_workcell(path)
    from urplanner_core.cli import main

    assert main(["library", "build", str(path), "--out", str(tmp_path / "lib")]) == 2
    assert not (tmp_path / "lib").exists()
    assert not list(tmp_path.glob("escape*")) and not list(tmp_path.parent.glob("escape*"))


@pytest.mark.slow
def test_build_errors_carry_their_own_advice(tmp_path, capsys):
    """A job locked by another process: the message says to wait or stop it; the CLI adds
    no "(run it again to resume)" of its own."""
    from urplanner_core.cli import main

    path = _workcell(tmp_path)
    out = tmp_path / "lib"
    held = []
    for job, _ in build_jobs(load_workcell(path), out):
        job.out.mkdir(parents=True)
        fd = os.open(job.out / LOCK_FILE, os.O_RDWR | os.O_CREAT)
        os.write(fd, b"4242\n")
        fcntl.flock(fd, fcntl.LOCK_EX)
        held.append(fd)
    try:
        assert main(["library", "build", str(path), "--out", str(out)]) == 2
    finally:
        for fd in held:
            os.close(fd)
    err = capsys.readouterr().err
    assert "still running in another process (pid 4242" in err
    assert "(run it again to resume)" not in err
    assert not (out / "library.yaml").exists()


@pytest.mark.slow
def test_ray_build_gives_the_same_manifest(built, tmp_path):
    pytest.importorskip("ray", reason="ray (optional extra) not installed")
    workcell, library = built
    ray_library = build_library(workcell, tmp_path / "lib", address="local")
    ours = yaml.safe_load((library.root / "library.yaml").read_text())
    theirs = yaml.safe_load((ray_library.root / "library.yaml").read_text())
    assert ours == theirs


@pytest.mark.slow
def test_ray_stop_cancels_the_task_and_its_child(tmp_path):
    pytest.importorskip("ray", reason="ray (optional extra) not installed")
    out = tmp_path / "run"
    stop = threading.Event()
    errors: list[BaseException] = []

    def target() -> None:
        try:
            run_jobs([_Sleeper("s", DEFAULT, out)], address="local", poll_s=0.05, stop=stop)
        except BaseException as exc:  # noqa: BLE001 - the test inspects it
            errors.append(exc)

    thread = threading.Thread(target=target)
    thread.start()
    pid = _child_pid(out)
    stop.set()
    thread.join(BOUND)
    assert not thread.is_alive() and errors and isinstance(errors[0], JobError)
    _until(lambda: _gone(pid), "the child's end")


def test_a_running_job_is_not_started_twice(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    job = TrainJob("busy", DEFAULT, out, ("--episodes", "1", *TINY))
    held = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT)
    try:
        os.write(held, b"777\n")
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(JobLocked, match=r"still running in another process \(pid 777"):
            run_job(job)
    finally:
        os.close(held)
    assert not (out / "metrics.jsonl").exists() and not (out / DONE_FILE).exists()
