"""Training jobs: independent ``urplanner train`` runs behind one interface.

A :class:`TrainJob` is one run (scene YAML, output folder, ``urplanner train`` options).
:func:`run_job` runs it as a child process and is the only code that trains: the local
backend calls it from a thread per running job, the Ray backend (``address`` given, the
optional ``ray`` extra) calls the very same function as a Ray task, so both give the same
outputs. On a Ray cluster the output folders must be on a filesystem every node sees.

**Identity.** A job's :attr:`TrainJob.identity` (:func:`job_identity`) hashes everything
that shapes its run: the scene's content hash, the ``urplanner train`` options, the content
of the files they name (``--init-from``) and :data:`JOB_FORMAT`. :func:`run_job` records
it in ``OUT/job.json`` when the run starts and when it is done. A job is done only for the
identity it finished with, and a folder holding a run of another identity is refused with
the reason, never trained into or shipped from: a changed job trains in a fresh folder
(``library build`` and the background trainer name their run folders after the identity).
A ``job.json`` without an identity (written before identities were recorded) counts as
done.

**Resumable.** A finished job is skipped by a later :func:`run_jobs`; a job killed mid-run
restarts with ``--resume`` from its last checkpoint (``urplanner train`` resumes to the
metrics of an uninterrupted run), or from scratch (``--overwrite`` of its own partial run)
when it had written none. ``OUT/job.lock`` is locked while a job's child runs (and holds
the child's pid), so a rerun never trains into a folder an orphaned child still writes.

**Stopping.** :func:`run_job` and :func:`run_jobs` take a ``stop`` event: once it is set, a
running child gets SIGTERM, SIGKILL ``grace_s`` later if it still lives, and the job raises
:class:`JobStopped` (a rerun resumes it); jobs not started yet do not start. An exception in
the calling thread (a KeyboardInterrupt) ends the children the same way before it
propagates, so no training outlives its caller's clean-up.

Progress: while jobs run, :func:`run_jobs` reads each job's ``metrics.jsonl`` every
``poll_s`` and reports ``(job, episodes done, episodes asked)`` on a change.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from urplanner_core.lifetime import child_env

#: The marker a job writes into its output folder (``running`` or ``done``, its identity).
DONE_FILE = "job.json"
#: Held (``flock``) by a running job and its child process; holds the child's pid.
LOCK_FILE = "job.lock"
#: Bumped when a change of the code makes earlier runs unfit to ship (part of the identity).
JOB_FORMAT = 1
#: ``urplanner train`` options whose value is a file that shapes the run (hashed by content).
FILE_OPTIONS = ("--init-from",)
#: Seconds a stopped child has between SIGTERM and SIGKILL.
STOP_GRACE_S = 2.0
#: Seconds between checks of the stop event while a child runs.
STOP_POLL_S = 0.1


class JobError(RuntimeError):
    """A training job failed; the message names the job and says what to do."""


class JobStopped(JobError):
    """A job was stopped (its ``stop`` event was set); a rerun resumes it."""


class JobLocked(JobError):
    """A job's folder is locked by a child of another process that still trains."""


def job_identity(scene_hash: str, args: Sequence[str]) -> str:
    """SHA-256 of what shapes a run: ``scene_hash`` (the scene's content hash), the
    ``urplanner train`` options ``args``, the content of the files named by
    :data:`FILE_OPTIONS` and :data:`JOB_FORMAT`."""
    options = [str(a) for a in args]
    files: dict[str, str] = {}
    for k, arg in enumerate(options):
        for flag in FILE_OPTIONS:
            value = None
            if arg == flag and k + 1 < len(options):
                value = options[k + 1]
            elif arg.startswith(flag + "="):
                value = arg.split("=", 1)[1]
            if value is not None and Path(value).is_file():
                files[value] = hashlib.sha256(Path(value).read_bytes()).hexdigest()
    payload = {"format": JOB_FORMAT, "scene": scene_hash, "args": options, "files": files}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class TrainJob:
    """One ``urplanner train`` run.

    Attributes:
        name: label (progress lines, library entry).
        scene: scene YAML path.
        out: the run's output folder.
        args: further ``urplanner train`` options (``--episodes``, ``--critics``, …).
        validate_by: the wall-clock time (``time.time()``) by which the run should have
            validated (``urplanner train --validate-by``, added to the command line). When,
            not what: not part of the :attr:`identity`, so a rerun with a later deadline
            resumes the same run.
    """

    name: str
    scene: Path
    out: Path
    args: tuple[str, ...] = ()
    validate_by: float | None = None

    @property
    def episodes(self) -> int:
        """The episodes asked for (``--episodes``, else ``urplanner train``'s default)."""
        from urplanner_core.training.trainer import TrainConfig

        args = list(self.args)
        if "--episodes" in args and args.index("--episodes") + 1 < len(args):
            return int(args[args.index("--episodes") + 1])
        return TrainConfig.episodes

    @cached_property
    def identity(self) -> str:
        """:func:`job_identity` of the scene file and the options (computed once).
        Raises :class:`JobError` when the scene does not load."""
        from urplanner_core.scene.scene import SceneError, load_scene

        try:
            scene = load_scene(self.scene)
        except (SceneError, OSError) as exc:
            raise JobError(f"job {self.name}: its scene does not load: {exc}") from None
        return job_identity(scene.content_hash, self.args)

    def recorded(self) -> dict[str, object]:
        """``OUT/job.json`` (``{}`` when missing or unreadable)."""
        return _read_json(self.out / DONE_FILE)

    @property
    def done(self) -> bool:
        """The job finished, in an earlier or this run, with this identity."""
        record = self.recorded()
        if record.get("status") != "done":
            return False
        if record.get("identity") is None:
            return True  # a marker from before identities were recorded
        try:
            return record["identity"] == self.identity
        except JobError:
            return False

    @property
    def policy(self) -> Path:
        """The run's policy to ship: ``policy_best.pt`` (best validation), else
        ``policy.pt`` (runs without periodic evaluation)."""
        best = self.out / "policy_best.pt"
        return best if best.exists() else self.out / "policy.pt"

    def command(self, restart: bool = False) -> list[str]:
        """The child process's command line: ``--resume`` when a checkpoint exists, else
        ``--overwrite`` when ``restart`` (this job's own run, killed before its first
        checkpoint)."""
        cmd = [sys.executable, "-m", "urplanner_core.cli", "train", "--scene", str(self.scene)]
        cmd += ["--out", str(self.out), "--no-progress", *self.args]
        if self.validate_by is not None:
            cmd += ["--validate-by", f"{self.validate_by:.3f}"]
        if (self.out / "checkpoint.pt").exists():
            cmd.append("--resume")
        elif restart:
            cmd.append("--overwrite")
        return cmd

    def episodes_done(self) -> int:
        """Episodes in the run's ``metrics.jsonl`` so far."""
        try:
            with (self.out / "metrics.jsonl").open() as fh:
                return sum(1 for _ in fh)
        except OSError:
            return 0


@dataclass(frozen=True)
class JobResult:
    """A finished job: its policy, training time (s) and whether this call trained it
    (``False``: it was done already)."""

    job: TrainJob
    policy: Path
    training_time_s: float
    trained: bool


def run_job(
    job: TrainJob, stop: threading.Event | None = None, grace_s: float = STOP_GRACE_S
) -> JobResult:
    """Run ``job`` to the end in a child process (resuming its checkpoint) and mark it
    done; a job already done returns at once. ``stop``: set it to end the child (module
    docstring). Raises :class:`JobError` on failure (:class:`JobStopped`,
    :class:`JobLocked`)."""
    identity = job.identity
    if job.done:
        record = job.recorded()
        return JobResult(job, job.policy, float(record.get("training_time_s", 0.0)), False)
    if stop is not None and stop.is_set():
        raise JobStopped(f"job {job.name}: stopped before it started")
    job.out.mkdir(parents=True, exist_ok=True)
    log = job.out / "job.log"
    # The lock's file description is shared with the child, so it is held while either
    # lives: a rerun after the caller was killed does not start a second writer of OUT
    # while the orphaned child still trains.
    lock = os.open(job.out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(lock, 32, 0).decode(errors="replace").strip() or "unknown"
            raise JobLocked(
                f"job {job.name}: still running in another process (pid {pid}; "
                f"{job.out / LOCK_FILE} is locked); wait for it to end, or stop it and run "
                "again to resume"
            ) from None
        recorded = job.recorded().get("identity")
        if recorded is not None and recorded != identity:
            raise JobError(
                f"job {job.name}: {job.out} holds a run of other settings (identity "
                f"{str(recorded)[:12]}, this job's {identity[:12]}: its scene or train options "
                "changed); train it into a fresh folder, or remove that one"
            )
        _write_json(job.out / DONE_FILE, {"status": "running", "identity": identity})
        with log.open("a") as fh:
            proc = subprocess.Popen(
                job.command(restart=recorded == identity),
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=_child_env(),
                pass_fds=(lock,),
            )
        os.ftruncate(lock, 0)
        os.pwrite(lock, f"{proc.pid}\n".encode(), 0)
        code = _wait(proc, stop, grace_s)
    finally:
        os.close(lock)
    if code is None:
        raise JobStopped(
            f"job {job.name}: stopped (its child was ended); run it again to resume from its "
            "last checkpoint"
        )
    if code < 0:
        raise JobError(
            f"job {job.name}: urplanner train was killed by signal {-code}; run it again to "
            "resume from its last checkpoint"
        )
    if code != 0:
        tail = log.read_text(errors="replace")[-2000:]
        raise JobError(f"job {job.name}: urplanner train exited {code}:\n{tail}")
    summary = _read_json(job.out / "summary.json")
    seconds = float(summary.get("training_time_s", 0.0))
    record = {
        "status": "done",
        "identity": identity,
        "policy": job.policy.name,
        "training_time_s": seconds,
    }
    _write_json(job.out / DONE_FILE, record)
    return JobResult(job, job.policy, seconds, True)


def _wait(proc: subprocess.Popen, stop: threading.Event | None, grace_s: float) -> int | None:
    """The child's exit status, or ``None`` when ``stop`` ended it. Whatever ends the wait
    (the stop event, an exception in this thread), the child does not outlive it."""
    try:
        while True:
            try:
                return proc.wait(timeout=STOP_POLL_S)
            except subprocess.TimeoutExpired:
                if stop is not None and stop.is_set():
                    _end(proc, grace_s)
                    return None
    finally:
        if proc.poll() is None:
            _end(proc, grace_s)


def _end(proc: subprocess.Popen, grace_s: float) -> None:
    """SIGTERM, then SIGKILL after ``grace_s``; returns once the child is reaped."""
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _read_json(path: Path) -> dict[str, object]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _write_json(path: Path, record: dict[str, object]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record) + "\n")
    os.replace(tmp, path)


def _child_env() -> dict[str, str]:
    """The environment of a child run: one torch thread unless the caller chose, and this
    process as the parent it must not outlive (:mod:`urplanner_core.lifetime`)."""
    env = child_env()
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


Progress = Callable[[TrainJob, int, int], None]


def run_jobs(
    jobs: Sequence[TrainJob],
    address: str | None = None,
    parallel: int = 1,
    progress: Progress | None = None,
    poll_s: float = 1.0,
    stop: threading.Event | None = None,
    grace_s: float = STOP_GRACE_S,
) -> list[JobResult]:
    """Run ``jobs`` (finished ones are skipped) and return their results in order.

    Args:
        jobs: the jobs; names must be unique.
        address: ``None``: local child processes, ``parallel`` at a time. Else a Ray
            address (``auto``, ``ray://host:10001``, or ``local`` to start one here):
            each job is a Ray task of one CPU running :func:`run_job`.
        parallel: jobs at a time on the local backend.
        progress: called with ``(job, episodes done, episodes asked)`` when it changes.
        poll_s: seconds between progress reads.
        stop: set it to stop every job (module docstring; Ray: the tasks are cancelled).
        grace_s: seconds a stopped child has between SIGTERM and SIGKILL.

    Raises :class:`JobError` for the first job that fails (the others run to the end
    first, so a rerun resumes only what is left).
    """
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError(f"run_jobs: job names must be unique, got {names}")
    if parallel < 1:
        raise ValueError(f"run_jobs: parallel must be >= 1, got {parallel}")
    halt = stop if stop is not None else threading.Event()
    reporter = _Reporter(jobs, progress)
    if address is None:
        finished = threading.Event()

        def one(job: TrainJob) -> JobResult:
            try:
                return run_job(job, halt, grace_s)
            finally:
                finished.set()

        with ThreadPoolExecutor(max_workers=parallel) as pool:
            futures = [pool.submit(one, job) for job in jobs]
            try:
                # Not concurrent.futures.wait: a KeyboardInterrupt between the locks it
                # takes one by one leaves a future's lock held, and the worker that
                # finishes that future (after ending its child) then waits on it forever.
                while not all(f.done() for f in futures):
                    finished.wait(poll_s)
                    finished.clear()
                    reporter.poll()
            except BaseException:
                halt.set()  # the pool joins its threads on the way out: end their children
                raise
            reporter.poll()
            return _collect([f.exception() for f in futures], [_value(f) for f in futures])
    return _run_ray(jobs, address, reporter, poll_s, halt)


def _value(future: Future) -> JobResult | None:
    return None if future.exception() is not None else future.result()


def _collect(
    failures: Sequence[BaseException | None], results: Sequence[JobResult | None]
) -> list[JobResult]:
    for exc in failures:
        if exc is not None:
            raise exc
    return [r for r in results if r is not None]


class _Reporter:
    """Calls ``progress`` for each job whose episode count changed since the last poll."""

    def __init__(self, jobs: Sequence[TrainJob], progress: Progress | None) -> None:
        self.jobs = list(jobs)
        self.progress = progress
        self.seen: dict[str, int] = {}
        self.lock = threading.Lock()

    def poll(self) -> None:
        if self.progress is None:
            return
        with self.lock:
            for job in self.jobs:
                done = job.episodes if job.done else job.episodes_done()
                if self.seen.get(job.name) != done:
                    self.seen[job.name] = done
                    self.progress(job, done, job.episodes)


def ray_available() -> bool:
    """Whether the optional ``ray`` package imports."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _run_ray(
    jobs: Sequence[TrainJob],
    address: str,
    reporter: _Reporter,
    poll_s: float,
    halt: threading.Event,
) -> list[JobResult]:
    try:
        import ray
    except ImportError:
        raise JobError(
            "a Ray address was given but ray is not installed: pip install 'ray[default]' "
            "(or leave the address out to train in local processes)"
        ) from None
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(run_job)
        refs = [task.remote(job) for job in jobs]
        pending = list(refs)
        try:
            while pending and not halt.is_set():
                _, pending = ray.wait(pending, num_returns=len(pending), timeout=poll_s)
                reporter.poll()
        finally:
            # A cancelled task gets a KeyboardInterrupt, and run_job ends its child.
            if pending:
                for ref in pending:
                    ray.cancel(ref)
        failures: list[BaseException | None] = []
        results: list[JobResult | None] = []
        for job, ref in zip(jobs, refs, strict=True):
            try:
                results.append(ray.get(ref))
                failures.append(None)
            except Exception as exc:  # a Ray task error wraps the JobError
                cause = getattr(exc, "cause", None)
                if not isinstance(cause, BaseException):
                    cause = (
                        JobStopped(f"job {job.name}: stopped (its Ray task was cancelled)")
                        if halt.is_set()
                        else JobError(str(exc))
                    )
                failures.append(cause)
                results.append(None)
        reporter.poll()
        return _collect(failures, results)
    finally:
        if started:
            ray.shutdown()
