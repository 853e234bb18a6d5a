"""Training jobs: independent ``urplanner train`` runs behind one interface.

A :class:`TrainJob` is one run (scene YAML, output folder, ``urplanner train`` options).
:func:`run_job` runs it as a child process and is the only code that trains: the local
backend calls it from a thread per running job, the Ray backend (``address`` given, the
optional ``ray`` extra) calls the very same function as a Ray task, so both give the same
outputs. On a Ray cluster the output folders must be on a filesystem every node sees.

Resumable: a finished job leaves ``OUT/job.json`` (``status: done``) and is skipped by a
later :func:`run_jobs`; a job killed mid-run restarts with ``--resume`` from its last
checkpoint (``urplanner train`` resumes to the metrics of an uninterrupted run), or from
scratch when it had written none. ``OUT/job.lock`` is locked while a job's child runs, so
a rerun never trains into a folder an orphaned child still writes.

Progress: while jobs run, :func:`run_jobs` reads each job's ``metrics.jsonl`` every
``poll_s`` and reports ``(job, episodes done, episodes asked)`` on a change.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

#: The marker a finished job writes into its output folder.
DONE_FILE = "job.json"
#: Held (``flock``) by a running job and its child process.
LOCK_FILE = "job.lock"


class JobError(RuntimeError):
    """A training job failed; the message names the job and ends with its output."""


@dataclass(frozen=True)
class TrainJob:
    """One ``urplanner train`` run.

    Attributes:
        name: label (progress lines, library entry).
        scene: scene YAML path.
        out: the run's output folder.
        args: further ``urplanner train`` options (``--episodes``, ``--critics``, …).
    """

    name: str
    scene: Path
    out: Path
    args: tuple[str, ...] = ()

    @property
    def episodes(self) -> int:
        """The episodes asked for (``--episodes``, else ``urplanner train``'s default)."""
        from urplanner_core.training.trainer import TrainConfig

        args = list(self.args)
        if "--episodes" in args and args.index("--episodes") + 1 < len(args):
            return int(args[args.index("--episodes") + 1])
        return TrainConfig.episodes

    @property
    def done(self) -> bool:
        """The job finished in an earlier or this run (``OUT/job.json`` says so)."""
        try:
            return json.loads((self.out / DONE_FILE).read_text()).get("status") == "done"
        except (OSError, ValueError, AttributeError):
            return False

    @property
    def policy(self) -> Path:
        """The run's policy to ship: ``policy_best.pt`` (best validation), else
        ``policy.pt`` (runs without periodic evaluation)."""
        best = self.out / "policy_best.pt"
        return best if best.exists() else self.out / "policy.pt"

    def command(self) -> list[str]:
        """The child process's command line (``--resume`` when a checkpoint exists)."""
        cmd = [sys.executable, "-m", "urplanner_core.cli", "train", "--scene", str(self.scene)]
        cmd += ["--out", str(self.out), "--no-progress", *self.args]
        if (self.out / "checkpoint.pt").exists():
            cmd.append("--resume")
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


def run_job(job: TrainJob) -> JobResult:
    """Run ``job`` to the end in a child process (resuming its checkpoint) and mark it
    done; a job already done returns at once. Raises :class:`JobError` on failure."""
    if job.done:
        record = json.loads((job.out / DONE_FILE).read_text())
        return JobResult(job, job.policy, float(record.get("training_time_s", 0.0)), False)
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
            raise JobError(
                f"job {job.name}: still running in another process ({job.out / LOCK_FILE} "
                "is locked); wait for it, or stop it and run again to resume"
            ) from None
        with log.open("a") as fh:
            proc = subprocess.run(
                job.command(),
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=_child_env(),
                check=False,
                pass_fds=(lock,),
            )
    finally:
        os.close(lock)
    if proc.returncode != 0:
        tail = log.read_text()[-2000:]
        raise JobError(f"job {job.name}: urplanner train exited {proc.returncode}:\n{tail}")
    summary = _read_json(job.out / "summary.json")
    seconds = float(summary.get("training_time_s", 0.0))
    record = {"status": "done", "policy": job.policy.name, "training_time_s": seconds}
    tmp = job.out / (DONE_FILE + ".tmp")
    tmp.write_text(json.dumps(record) + "\n")
    os.replace(tmp, job.out / DONE_FILE)
    return JobResult(job, job.policy, seconds, True)


def _read_json(path: Path) -> dict[str, object]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _child_env() -> dict[str, str]:
    """The environment of a child run: one torch thread unless the caller chose."""
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


Progress = Callable[[TrainJob, int, int], None]


def run_jobs(
    jobs: Sequence[TrainJob],
    address: str | None = None,
    parallel: int = 1,
    progress: Progress | None = None,
    poll_s: float = 1.0,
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

    Raises :class:`JobError` for the first job that fails (the others run to the end
    first, so a rerun resumes only what is left).
    """
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError(f"run_jobs: job names must be unique, got {names}")
    if parallel < 1:
        raise ValueError(f"run_jobs: parallel must be >= 1, got {parallel}")
    reporter = _Reporter(jobs, progress)
    if address is None:
        with ThreadPoolExecutor(max_workers=parallel) as pool:
            futures = [pool.submit(run_job, job) for job in jobs]
            pending: set[Future] = set(futures)
            while pending:
                _, pending = wait(pending, timeout=poll_s, return_when=FIRST_COMPLETED)
                reporter.poll()
            reporter.poll()
            return _collect([f.exception() for f in futures], [_value(f) for f in futures])
    return _run_ray(jobs, address, reporter, poll_s)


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
    jobs: Sequence[TrainJob], address: str, reporter: _Reporter, poll_s: float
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
        while pending:
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=poll_s)
            reporter.poll()
        failures: list[BaseException | None] = []
        results: list[JobResult | None] = []
        for ref in refs:
            try:
                results.append(ray.get(ref))
                failures.append(None)
            except Exception as exc:  # a Ray task error wraps the JobError
                cause = getattr(exc, "cause", None)
                failures.append(cause if isinstance(cause, BaseException) else JobError(str(exc)))
                results.append(None)
        reporter.poll()
        return _collect(failures, results)
    finally:
        if started:
            ray.shutdown()
