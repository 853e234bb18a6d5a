"""Background sub-policy training within bounds: the settle time (injected clock; a moving
box trains nothing), the validation gate (a sub-policy joins only if it beats what answered
before, else the library is unchanged), the cap (the oldest auto entry is evicted, a
hand-built one never), the shipped models are never written, and close() ends a running
training child. Only the close test trains (a tiny run, ended at once); the others give
the trainer a finished run (the shipped default policy, or an untrained one)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.config import algorithm_config
from urplanner_core.agents.policy import load_policy, save_policy
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.library import auto_train
from urplanner_core.library.auto_train import SubPolicyTrainer, validate_sub_policy
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.updates import ObstacleUpdate, apply_updates
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene, scene_from_dict
from urplanner_core.training.jobs import LOCK_FILE, JobResult, JobStopped

SHIPPED = models_dir() / "policies" / "default.pt"  # trained for the default scene
CONFIG = PipelineConfig(retries=0)
TINY = (
    "--critics", "1", "--max-steps", "20", "--set", "hidden=[16]", "--set", "warmup_steps=10",
    "--set", "batch_size=8", "--checkpoint-every", "1", "--threads", "1",
)  # fmt: skip
BOUND = 60.0


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


def _untrained(scene, path: Path) -> Path:
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    config = algorithm_config("ape2", 1, hidden=(16,))
    agent = ActorCriticAgent(env.obs_dim, env.action_dim, config, 0, offset, scale)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_policy(path, agent, scene, EnvConfig(), env.max_joint_step)
    return path


def _elsewhere(scene, name):
    """The default scene with its target region moved 30 cm (no goal of ours is in it)."""
    data = scene.to_dict()
    data["target_region"] = {**data["target_region"], "center": [0.55, 0.0, 0.52]}
    return scene_from_dict(data, scene.source, name=name, robot=scene.robot)


def _goal(scene):
    region = scene.target_region
    return scene.goal_in_base(region.center, region.rotation)


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _finished(policy: Path, calls: list | None = None):
    """A run_jobs that returns a finished run with ``policy`` (no training)."""

    def run_jobs(jobs, address=None, stop=None, grace_s=0.0, **_):
        if calls is not None:
            calls.append(jobs[0])
        return [JobResult(jobs[0], policy, 1.0, True)]

    return run_jobs


def _until(condition, what: str) -> None:
    deadline = time.monotonic() + BOUND
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {BOUND:g} s"
        time.sleep(0.02)


def test_settle_time_a_moving_box_trains_nothing(scene, tmp_path, monkeypatch):
    calls: list = []

    def blocked(jobs, address=None, stop=None, grace_s=0.0, **_):
        calls.append(jobs[0])
        assert stop.wait(BOUND)
        raise JobStopped("stopped")

    monkeypatch.setattr(auto_train, "run_jobs", blocked)
    clock = _Clock()
    library = PolicyLibrary.load(tmp_path / "lib", create=True)
    trainer = SubPolicyTrainer(library, tmp_path / "runs", settle_s=10.0, clock=clock)
    planner = LivePlanner(scene, None, CONFIG, library, trainer)  # observes the start scene
    goal = _goal(scene)
    # A 5 cm box moved every 5 s for 80 s: every layout is younger than the settle time.
    moved = scene
    for step in range(16):
        clock.now = 5.0 * step
        box = ObstacleUpdate("add" if step == 0 else "move", "box", "box", (0.05,) * 3,
                             (0.3, 0.45 + 0.01 * step, 0.1))  # fmt: skip
        moved = apply_updates(moved, [box])
        trainer.observe(moved)
        clock.now += 4.0
        note = trainer.request(moved, goal)
        assert note.startswith("no sub-policy trains yet: the scene changed 4.0 s ago"), note
    assert calls == [] and trainer.running is None
    # Held still for 10 s: the next query starts one training, and only one.
    clock.now += 6.0
    assert trainer.request(moved, goal).startswith("training sub-policy 'auto_")
    assert "is being trained already" in trainer.request(moved, goal)
    _until(lambda: calls, "the training")
    assert len(calls) == 1 and calls[0].scene.exists()
    # An applied update restarts the settle time (LivePlanner tells the trainer).
    planner.update([ObstacleUpdate("remove", "bin_left")])
    clock.now += 3.0
    assert "changed 3.0 s ago" in trainer.request(planner.scene, goal)
    assert trainer.close(BOUND) and trainer.running is None and trainer.closed
    assert trainer.request(moved, goal) == (
        "background training is stopped (the trainer was closed)"
    )
    assert not (tmp_path / "lib" / "library.yaml").exists()


def test_gate_compares_with_what_answered_before(scene, tmp_path):
    untrained = load_policy(_untrained(scene, tmp_path / "u.pt"), scene)
    shipped = load_policy(SHIPPED, scene)
    empty = PolicyLibrary.load(tmp_path / "empty", create=True)
    good = PolicyLibrary.load(tmp_path / "good", create=True)
    good.add("good", SHIPPED, scene)
    # Nothing applied before: the fallback answered, which is no learned answer.
    verdict = validate_sub_policy(empty, "cand", scene, shipped, 3, CONFIG)
    assert verdict.passed and verdict.before == 0 and verdict.new >= 1
    assert verdict.answered_before == ("the fallback",) * 3
    # An entry that answers them: an untrained sub-policy does not beat it.
    verdict = validate_sub_policy(good, "cand", scene, untrained, 3, CONFIG)
    assert not verdict.passed and verdict.new == 0 and verdict.before >= 1
    assert set(verdict.answered_before) == {"good"}
    assert "answered 0 of 3 validation goals learned, what answered them before (good)" in (
        verdict.text()
    )
    assert validate_sub_policy(good, "cand", scene, untrained, 0).passed  # no gate


def test_a_sub_policy_that_does_not_beat_the_fallback_is_not_added(scene, tmp_path, monkeypatch):
    library = PolicyLibrary.load(tmp_path / "lib", create=True)
    library.add("hand", _untrained(_elsewhere(scene, "hand"), tmp_path / "h.pt"),
                _elsewhere(scene, "hand"))  # fmt: skip
    before = {p.name: p.read_bytes() for p in library.root.iterdir() if p.is_file()}
    calls: list = []
    monkeypatch.setattr(
        auto_train, "run_jobs", _finished(_untrained(scene, tmp_path / "u.pt"), calls)
    )
    notes: list[str] = []
    trainer = SubPolicyTrainer(
        library, tmp_path / "runs", settle_s=0.0, validation_goals=2, config=CONFIG,
        on_note=notes.append,
    )  # fmt: skip
    goal = _goal(scene)
    assert trainer.request(scene, goal).startswith("training sub-policy")
    assert trainer.join(BOUND) and trainer.last_error is None
    assert len(notes) == 1 and "trained but not added: it answered 0 of 2" in notes[0]
    assert "(the fallback) 0" in notes[0]
    assert library.names() == ["hand"]
    assert {p.name: p.read_bytes() for p in library.root.iterdir() if p.is_file()} == before
    again = trainer.request(scene, goal)
    assert "was trained for this query already and not added" in again and len(calls) == 1


def test_cap_evicts_the_oldest_auto_entry_never_a_hand_built_one(scene, tmp_path, monkeypatch):
    library = PolicyLibrary.load(tmp_path / "lib", create=True)
    for name, auto in (("hand", False), ("auto_old1", True), ("auto_old2", True)):
        cell = _elsewhere(scene, name)
        info = {"auto": True} if auto else None
        library.add(name, _untrained(cell, tmp_path / f"{name}.pt"), cell, info=info)
    shipped = tmp_path / "shipped.pt"
    shutil.copyfile(SHIPPED, shipped)
    monkeypatch.setattr(auto_train, "run_jobs", _finished(shipped))
    added, notes = [], []
    trainer = SubPolicyTrainer(
        library, tmp_path / "runs", settle_s=0.0, max_entries=2, validation_goals=2,
        config=CONFIG, on_added=added.append, on_note=notes.append,
    )  # fmt: skip
    assert trainer.request(scene, _goal(scene)).startswith("training sub-policy")
    assert trainer.join(BOUND) and trainer.last_error is None, trainer.last_error
    (entry,) = added
    assert library.names() == ["hand", "auto_old2", entry.name]
    assert PolicyLibrary.load(library.root).names() == library.names()
    assert not (library.root / "auto_old1.pt").exists()
    assert not (library.root / "auto_old1.yaml").exists()
    assert (library.root / "hand.pt").exists()
    assert entry.auto and entry.info["validation"]["before"] == 0
    assert entry.info["validation"]["new"] >= 1
    assert notes == ["evicted the oldest auto sub-policies auto_old1 (at most 2 auto entries)"]
    # Retrieval now answers the query learned with the new entry.
    planner = LivePlanner(scene, None, CONFIG, library)
    request = PlanningRequest(_goal(scene), scene.start_configuration, timeout=20.0)
    response = planner.plan(request, np.random.default_rng(0))
    assert f"sub-policy '{entry.name}' retrieved" in response.message


def test_the_shipped_models_are_never_written(scene, tmp_path):
    shipped = PolicyLibrary.load(models_dir() / "libraries" / "desk")
    manifest = (shipped.root / "library.yaml").read_bytes()
    with pytest.raises(LibraryError, match="shipped with URPlanner .* name a writable library"):
        SubPolicyTrainer(shipped, tmp_path / "runs")
    mine = PolicyLibrary.load(tmp_path / "lib", create=True)
    with pytest.raises(LibraryError, match="the run folder .* shipped with URPlanner"):
        SubPolicyTrainer(mine, models_dir() / "libraries" / "desk" / "auto_runs")
    assert (shipped.root / "library.yaml").read_bytes() == manifest
    assert not (shipped.root / "auto_runs").exists() and not (tmp_path / "runs").exists()
    with pytest.raises(ValueError, match="settle_s must be >= 0"):
        SubPolicyTrainer(mine, tmp_path / "runs", settle_s=float("nan"))
    with pytest.raises(ValueError, match="max_entries must be >= 1"):
        SubPolicyTrainer(mine, tmp_path / "runs", max_entries=0)


@pytest.mark.slow
def test_close_ends_a_running_training_child(scene, tmp_path):
    """A real background training (long enough not to end by itself) through the live
    planner's query path; LivePlanner.close() ends its child within a bound."""
    library = PolicyLibrary.load(tmp_path / "lib", create=True)
    trainer = SubPolicyTrainer(
        library, tmp_path / "runs", ("--episodes", "5000", *TINY), settle_s=0.0,
        validation_goals=0, grace_s=1.0,
    )  # fmt: skip
    planner = LivePlanner(scene, None, CONFIG, library, trainer)
    note = trainer.request(scene, _goal(scene))
    assert note.startswith("training sub-policy"), note
    locks = lambda: [p for p in (tmp_path / "runs").rglob(LOCK_FILE) if p.read_text().strip()]  # noqa: E731
    _until(lambda: locks(), "the training child")
    (lock,) = locks()
    pid = int(lock.read_text())
    _until(lambda: (lock.parent / "metrics.jsonl").exists(), "the first episode")
    planner.close()
    assert trainer.running is None and trainer.join(0)
    _until(lambda: not Path(f"/proc/{pid}").exists(), "the child's end")
    assert library.names() == [] and not (library.root / "library.yaml").exists()
    assert "stopped" in trainer.request(scene, _goal(scene))
