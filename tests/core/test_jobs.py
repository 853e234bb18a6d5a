"""Training jobs and library builds: one job interface, progress per job, resume of a
killed job or build without retraining finished sub-policies, and the same manifest from
the local and (when installed) the Ray backend. The runs are tiny (2 episodes of 20 steps)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from urplanner_core.library.build import build_library, load_workcell
from urplanner_core.library.library import PolicyLibrary
from urplanner_core.training.jobs import DONE_FILE, JobError, TrainJob, run_job, run_jobs

TINY = (
    "--critics", "1", "--max-steps", "20", "--set", "hidden=[16]", "--set", "warmup_steps=10",
    "--set", "batch_size=8", "--checkpoint-every", "1", "--threads", "1",
)  # fmt: skip
DEFAULT = Path(__file__).resolve().parents[2] / "models" / "scenes" / "default.yaml"


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_job_resumes_and_is_not_retrained(tmp_path):
    out = tmp_path / "run"
    first = TrainJob("a", DEFAULT, out, ("--episodes", "2", *TINY))
    seen: list[tuple[str, int, int]] = []
    (result,) = run_jobs([first], progress=lambda j, d, t: seen.append((j.name, d, t)))
    assert result.trained and result.policy == out / "policy.pt" and first.done
    assert seen[-1] == ("a", 2, 2)
    rows = _rows(out)
    assert [r["episode"] for r in rows] == [1, 2]
    # Done: a second call trains nothing (the checkpoint is untouched).
    stamp = (out / "checkpoint.pt").stat().st_mtime_ns
    (again,) = run_jobs([first])
    assert not again.trained and (out / "checkpoint.pt").stat().st_mtime_ns == stamp
    # A run killed after 2 of 4 episodes: a checkpoint, no job.json. It resumes there.
    (out / DONE_FILE).unlink()
    longer = TrainJob("a", DEFAULT, out, ("--episodes", "4", *TINY))
    assert "--resume" in longer.command()
    resumed = run_job(longer)
    assert resumed.trained
    rows4 = _rows(out)
    assert [r["episode"] for r in rows4] == [1, 2, 3, 4] and rows4[:2] == rows


def test_failing_job_names_itself(tmp_path):
    bad = TrainJob("broken", tmp_path / "missing.yaml", tmp_path / "run", ("--episodes", "1"))
    with pytest.raises(JobError, match="job broken: urplanner train exited 2"):
        run_jobs([bad])
    assert not bad.done


def _workcell(tmp_path: Path) -> Path:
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


def test_build_and_resume_of_a_killed_build(built):
    workcell, library = built
    assert library.names() == ["cell_a", "cell_b"]
    a, b = library.entries
    assert "b_volume" in a.scene.obstacles.names and "a_volume" not in a.scene.obstacles.names
    manifest = (library.root / "library.yaml").read_text()
    run_a = library.root / "build" / "cell_a" / "run"
    run_b = library.root / "build" / "cell_b" / "run"
    log_a = (run_a / "job.log").read_text()
    # Killed while b was running: b has a checkpoint but no job.json, a is done.
    (run_b / DONE_FILE).unlink()
    again = build_library(workcell, library.root)
    assert (run_a / "job.log").read_text() == log_a  # a was not run again
    assert (run_b / DONE_FILE).exists()
    assert (library.root / "library.yaml").read_text() == manifest
    assert PolicyLibrary.load(library.root).names() == again.names()


def test_ray_build_gives_the_same_manifest(built, tmp_path):
    pytest.importorskip("ray", reason="ray (optional extra) not installed")
    workcell, library = built
    ray_library = build_library(workcell, tmp_path / "lib", address="local")
    ours = yaml.safe_load((library.root / "library.yaml").read_text())
    theirs = yaml.safe_load((ray_library.root / "library.yaml").read_text())
    assert ours == theirs


def test_a_running_job_is_not_started_twice(tmp_path):
    import fcntl
    import os

    from urplanner_core.training.jobs import LOCK_FILE

    out = tmp_path / "run"
    out.mkdir()
    job = TrainJob("busy", DEFAULT, out, ("--episodes", "1", *TINY))
    held = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(JobError, match="still running in another process"):
            run_job(job)
    finally:
        os.close(held)
    assert not (out / "metrics.jsonl").exists()
