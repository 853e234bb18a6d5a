"""``urplanner fit`` and ``urplanner bench cells``: the ladder, resume, install, the bench's
bookkeeping; ``urplanner train --stop-validation`` and ``--expert demos``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest

from urplanner_core.agents import load_policy
from urplanner_core.bench import cells_bench
from urplanner_core.env import EnvConfig
from urplanner_core.errors import UserError
from urplanner_core.evaluation.workcell import rollout_answered
from urplanner_core.scene import load_scene
from urplanner_core.scene.families import generate
from urplanner_core.training import fit as fitting
from urplanner_core.training.trainer import TrainConfig, Trainer

TINY = {"warmup_steps": 32, "hidden": (32, 32), "batch_size": 16}


@pytest.fixture(scope="module")
def cell(tmp_path_factory) -> Path:
    """A generated tote cell (a family the recipe learns) as a YAML file."""
    path = tmp_path_factory.mktemp("cell") / "tote.yaml"
    path.write_text(generate("tote", 3).text)
    return path


def _quick(**kw) -> fitting.FitConfig:
    base = dict(budget_s=600.0, episodes=2, eval_every=1, eval_goals=1, rungs=("recipe",),
                evidence_calls=0)
    return fitting.FitConfig(**{**base, **kw})


def test_stalled_needs_window_evaluations_without_a_better_one():
    assert not fitting.stalled([0.0, 0.0, 0.0], 0.95)  # not more than the window yet
    assert fitting.stalled([0.2, 0.1, 0.2, 0.0], 0.95)
    assert not fitting.stalled([0.2, 0.1, 0.3, 0.0], 0.95)  # a better one within the window
    assert not fitting.stalled([1.0, 0.5, 0.5, 0.5], 0.95)  # at the target: not a stall
    assert fitting.stalled([0.0, 0.0, 0.0, 0.0, 0.0], 0.95)


def test_durations_and_config_are_checked():
    assert fitting.parse_duration("90") == 90.0
    assert fitting.parse_duration("10m") == 600.0
    assert fitting.parse_duration("1.5h") == 5400.0
    for bad in ("", "m", "abc", "-5m", "0", "inf"):
        with pytest.raises(ValueError, match="duration"):
            fitting.parse_duration(bad)
    with pytest.raises(ValueError, match="unknown"):
        fitting.FitConfig(rungs=("nope",))
    with pytest.raises(ValueError, match="target"):
        fitting.FitConfig(target=0.0)
    names = [r.name for r in fitting.ladder()]
    assert names == ["expert", "recipe", "critics5"]
    # Each rung draws its own seed; the recipe rung is the README's recipe.
    recipe = fitting.ladder(7)[1].args
    assert recipe[recipe.index("--critics") + 1] == "1" and recipe[recipe.index("--seed") + 1]
    assert [r.args[r.args.index("--seed") + 1] for r in fitting.ladder(7)] == ["7", "8", "9"]
    assert "demos" in fitting.ladder()[0].args
    assert [r.share for r in fitting.ladder()] == [0.6, 0.9, 1.0]


def test_trainer_stops_once_a_validation_reaches_stop_validation(tmp_path):
    scene = load_scene("default")
    config = TrainConfig(
        algo="ape2",
        critics=1,
        episodes=8,
        out=tmp_path / "run",
        checkpoint_every=2,
        env=EnvConfig(max_steps=10),
        agent_overrides=TINY,
        eval_every=2,
        eval_goals=1,
        stop_validation=0.5,
    )
    trainer = Trainer(scene, config)
    results = iter([0.25, 0.75, 1.0])
    trainer.evaluate_and_keep_best = lambda: next(results)
    rows = trainer.run(progress=False)
    assert len(rows) == 4  # stopped at the second validation (0.75 >= 0.5)
    with pytest.raises(ValueError, match="stop_validation"):
        replace(config, stop_validation=1.5)


@pytest.mark.slow
def test_fit_trains_installs_and_resumes(cell, tmp_path):
    out, policies = tmp_path / "fit", tmp_path / "policies"
    lines: list[str] = []
    result = fitting.fit(cell, out, policies, _quick(target=0.01, evidence_calls=1),
                         report=lines.append, progress=False)
    scene = load_scene(cell)
    # The installed policy's stage evidence, bound to that policy file.
    evidence = json.loads((policies / scene.name / "stages.json").read_text())
    assert evidence["calls"] >= 1 and any("stage evidence" in line for line in lines)
    assert result.policy == policies / f"{scene.name}.pt"
    # The installed policy is the chosen rung's validated one, for this cell.
    policy = load_policy(result.policy, scene)
    assert policy.metadata["episodes"] in (1, 2)
    record = json.loads((policies / scene.name / "fit.json").read_text())
    assert record["chosen"] == "recipe" and record["scene_hash"] == scene.content_hash
    assert (policies / scene.name / "validation.json").exists()
    # The share the policy's own rollout answered in validation goes with the rung's record.
    share = json.loads((policies / scene.name / "validation.json").read_text())["rollout_share"]
    assert record["rungs"][0]["rollout_share"] == share == result.rungs[0].rollout_share
    assert any("by the policy's own rollout" in line for line in lines)
    assert any("recipe: the former README recipe" in line for line in lines)
    assert any("installed" in line for line in lines)
    if result.success >= 0.01:
        assert result.status == "answered"
    # A rerun trains nothing (the rung is done) and installs the same policy again.
    before = result.policy.read_bytes()
    again = fitting.fit(cell, out, policies, _quick(target=0.01), report=lines.append,
                        progress=False)
    assert again.chosen == "recipe" and again.policy.read_bytes() == before
    assert again.rungs[0].wall_s >= result.rungs[0].wall_s
    # OUT holds this cell's fit: another cell is refused there.
    other = tmp_path / "other.yaml"
    other.write_text(generate("tote", 4).text)
    with pytest.raises(UserError, match="another cell"):
        fitting.fit(other, out, policies, _quick(), report=lines.append, progress=False)
    # A policy file that no fit of this cell wrote is not replaced without overwrite.
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / f"{scene.name}.pt").write_bytes(b"someone else's policy")
    with pytest.raises(UserError, match="no fit of this cell installed it"):
        fitting.fit(cell, out, foreign, _quick(target=0.01), report=lines.append,
                    progress=False)
    assert (foreign / f"{scene.name}.pt").read_bytes() == b"someone else's policy"
    fitting.fit(cell, out, foreign, _quick(target=0.01), overwrite=True, report=lines.append,
                progress=False)
    load_policy(foreign / f"{scene.name}.pt", scene)
    # A rung the budget stopped, and a rerun with the same budget: nothing is trained, the
    # rung keeps its validated policy, and the fit installs it again.
    folder = out / result.rungs[0].folder
    job = json.loads((folder / "job.json").read_text())
    (folder / "job.json").write_text(json.dumps({**job, "status": "stopped"}))
    state = json.loads((out / "fit.json").read_text())
    state["rungs"][0]["wall_s"] = 600.0
    (out / "fit.json").write_text(json.dumps(state))
    (policies / f"{scene.name}.pt").unlink()
    spent = fitting.fit(cell, out, policies, _quick(target=0.01), report=lines.append,
                        progress=False)
    assert spent.status == "budget" and spent.chosen == "recipe"
    assert spent.rungs[0].success == result.rungs[0].success
    assert spent.policy.read_bytes() == before


def test_fit_without_budget_starts_nothing(cell, tmp_path):
    lines: list[str] = []
    result = fitting.fit(cell, tmp_path / "fit", tmp_path / "policies",
                         _quick(budget_s=fitting.MIN_RUNG_S / 2), report=lines.append,
                         progress=False)
    assert result.status == "failed" and result.policy is None
    assert result.rungs[0].status == "not started"
    assert "nothing installed" in lines[-1]
    assert not (tmp_path / "policies").exists()


def test_each_rung_is_told_to_validate_a_validation_cycle_before_the_budget_ends(
    cell, tmp_path, monkeypatch
):
    """The fit gives every rung's run the budget's end less one validation cycle as the time
    to validate by (``urplanner train --validate-by``: the clone's correction rounds end
    before it); a run that fails is recorded with its reason."""
    import time

    from urplanner_core.training.jobs import JobError

    told = []

    def record(jobs, progress=None, stop=None):  # noqa: ARG001 (run_jobs' signature)
        told.extend(jobs)
        raise JobError("recorded, not run")

    monkeypatch.setattr(fitting, "run_jobs", record)
    start = time.time()
    result = fitting.fit(cell, tmp_path / "fit", tmp_path / "policies",
                         _quick(rungs=("expert", "recipe")), progress=False,
                         report=lambda _line: None)  # fmt: skip
    assert [job.name for job in told] == ["expert", "recipe"]
    for job in told:
        assert start + 600.0 - fitting.MIN_RUNG_S <= job.validate_by
        assert job.validate_by <= time.time() + 600.0 - fitting.MIN_RUNG_S
        assert job.command()[-2] == "--validate-by"
    assert result.policy is None and result.rungs[0].status == "failed"
    assert "recorded, not run" in result.rungs[0].note


def _validated(results: dict[str, tuple[float, float]]):
    """A ``run_jobs`` that "trains" each rung to the validation ``results[name]`` (success,
    rollout share), written as ``urplanner train`` writes it; the rungs run are recorded."""
    ran: list[str] = []

    def run(jobs, progress=None, stop=None):  # noqa: ARG001 (run_jobs' signature)
        for job in jobs:
            ran.append(job.name)
            success, share = results[job.name]
            job.out.mkdir(parents=True, exist_ok=True)
            (job.out / "policy_best.pt").write_bytes(job.name.encode())
            record = {"episode": 50, "success_rate": success, "rollout_share": share,
                      "tcp_length_m": 0.5, "classes": {}}
            (job.out / "policy_best.json").write_text(json.dumps(record))

    return run, ran


@pytest.mark.parametrize(
    ("results", "ran", "chosen"),
    [
        # The target reached with the rollout doing the work: the fit stops there.
        ({"expert": (1.0, 0.95)}, ["expert"], "expert"),
        # Reached, but later stages rescued most answers: the next rung tries, and the
        # rung whose own rollout answers is installed (success first, then the share).
        ({"expert": (1.0, 0.4), "recipe": (1.0, 1.0)}, ["expert", "recipe"], "recipe"),
        # No later rung does better: the one at the target is installed, and the cell
        # counts as answered.
        ({"expert": (1.0, 0.4), "recipe": (0.6, 1.0), "critics5": (0.97, 0.5)},
         ["expert", "recipe", "critics5"], "expert"),
    ],
)
def test_a_rung_at_the_target_whose_rollout_answers_little_sends_the_fit_on(
    cell, tmp_path, monkeypatch, results, ran, chosen
):
    run, recorded = _validated(results)
    monkeypatch.setattr(fitting, "run_jobs", run)
    lines: list[str] = []
    result = fitting.fit(cell, tmp_path / "fit", tmp_path / "policies",
                         _quick(rungs=("expert", "recipe", "critics5")), progress=False,
                         report=lines.append)  # fmt: skip
    assert recorded == ran
    assert result.chosen == chosen and result.status == "answered"
    assert result.policy.read_bytes() == chosen.encode()
    going_on = [line for line in lines if "tries for a policy whose rollout" in line]
    assert len(going_on) == (len(ran) > 1)
    if going_on:
        assert "its own rollout answered 40% (< 90%)" in going_on[0]
    # --rollout-target 0: success alone ends the fit, as before.
    run, recorded = _validated(results)
    monkeypatch.setattr(fitting, "run_jobs", run)
    fitting.fit(cell, tmp_path / "fit0", tmp_path / "policies0",
                _quick(rungs=("expert", "recipe", "critics5"), rollout_target=0.0),
                progress=False, report=lines.append)  # fmt: skip
    assert recorded == ["expert"]
    with pytest.raises(ValueError, match="rollout_target"):
        fitting.FitConfig(rollout_target=1.5)


def test_fit_refuses_a_scene_that_does_not_load(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(UserError, match="fit"):
        fitting.fit(bad, tmp_path / "fit", tmp_path / "policies", _quick(), progress=False)


@pytest.mark.slow
def test_expert_demos_fill_the_memory_with_verified_demonstrations(cell, tmp_path):
    from urplanner_core.diffusion.build import ExpertSetup, build_expert

    scene = load_scene(cell)
    memory, report = build_expert(
        scene, ExpertSetup(source="demos", demos_per_area=1), EnvConfig(), tmp_path / "em"
    )
    assert report["source"] == "demos" and report["demonstrations"] > 0
    assert "ed2_train_s" not in report  # no diffusion
    assert 0 < report["kept"] <= report["demonstrations"]
    assert memory.size() > 0
    with pytest.raises(ValueError, match="source"):
        ExpertSetup(source="nope")


def _response(success: bool, attempts: tuple[str, ...], fallback: bool = False):
    return SimpleNamespace(success=success, attempts=attempts, used_fallback=fallback,
                           message=attempts[-1] if attempts else "")


def test_bench_cells_names_the_causes_and_the_rollout_share():
    refused = _response(False, (
        "urplanner:c: terminal stage refused: the way to the goal pose (0.0123 m / 0.100 rad "
        "left) passes through obstacle 'shelf_mid' expanded by the safety margin a_r + a_o",
        "urplanner:c+proxy: goal not reached in 60 steps (position error 0.120 m)",
    ))
    assert cells_bench.cause(refused) == "terminal refused: shelf_mid"
    assert cells_bench.cause(_response(False, (
        "urplanner:c: goal not reached in 60 steps (position error 0.120 m)",))) == "step cap"
    assert cells_bench.cause(_response(False, (
        "urplanner:c: rollout overlapped an obstacle at step 4",))) == "rollout overlap"
    assert rollout_answered(_response(True, ("urplanner:c: verified",)))
    assert not rollout_answered(
        _response(True, ("urplanner:c: x", "urplanner:c+proxy: verified")))
    assert not rollout_answered(_response(True, ("rrtconnect: verified",), True))
    # The APE2-selection rollout is the policy's own; a stage after it is not.
    assert rollout_answered(_response(True, ("urplanner:c: x", "urplanner:c+ape2: verified")))
    assert not rollout_answered(_response(True, ("urplanner:c+ape2+via: verified",)))
    assert cells_bench.cell_seeds(5) == [101, 102, 103, 104, 105]
    assert cells_bench.cell_seeds(2, [7, 9, 11]) == [7, 9]


def test_bench_cells_table_pools_the_cells_of_a_family():
    def result(seed, learned, classical, rollout, causes, t):
        return {
            "family": "tote", "seed": seed, "time_to_policy_s": t,
            "classes": {"seen": {"queries": 10.0, "learned_answered": learned,
                                 "classical_answered": classical,
                                 "rollout_answered": rollout, "causes": causes}},
        }

    results = [result(101, 10, 10, 9, {}, 60), result(102, 8, 10, 6, {"step cap": 2}, 180)]
    text = cells_bench.table(results, ["seen"], 10)
    row = [line for line in text.splitlines() if line.startswith("| tote")][0]
    assert "| 101, 102 |" in row and "| 2.0 / 3.0 |" in row
    assert "90% (100%)" in row and "| 75% |" in row and "step cap (2)" in row


@pytest.mark.slow
def test_bench_cells_runs_and_resumes_a_family(tmp_path, capsys):
    from urplanner_core.cli import main

    argv = ["bench", "cells", "--families", "tote", "--cells", "1", "--n", "2", "--episodes",
            "2", "--eval-every", "1", "--eval-goals", "1", "--classes", "seen", "--rungs",
            "recipe", "--evidence-calls", "2", "--work", str(tmp_path / "work"), "--out",
            str(tmp_path / "b.md")]
    # Two cells on two worker processes first; then the family alone resumes from them.
    assert main([*argv[:3], "tote,shelf_bay", *argv[4:], "--parallel", "2"]) == 0
    assert (tmp_path / "work" / "shelf_bay" / "101" / "result.json").exists()
    assert main(argv) == 0
    result = json.loads((tmp_path / "work" / "tote" / "101" / "result.json").read_text())
    assert result["classes"]["seen"]["queries"] == 2.0
    # The fit measured its stage evidence on 2 calls per class (5 classes).
    stages = list((tmp_path / "work" / "tote" / "101" / "policies").rglob("stages.json"))
    assert len(stages) == 1 and json.loads(stages[0].read_text())["calls"] == 10
    assert "Command: `urplanner bench cells" in (tmp_path / "b.md").read_text()
    # The rerun reads the cell's result instead of fitting again.
    stamp = (tmp_path / "work" / "tote" / "101" / "result.json").stat().st_mtime_ns
    assert main(argv) == 0
    assert (tmp_path / "work" / "tote" / "101" / "result.json").stat().st_mtime_ns == stamp
    assert "| tote | 101 |" in capsys.readouterr().out
    assert main(["bench", "cells", "--families", "nope", "--work", str(tmp_path / "w")]) == 2
    assert "--families: unknown ['nope']" in capsys.readouterr().err


def test_a_rung_is_stopped_when_it_stalls_or_its_time_is_up(tmp_path):
    import time

    rows = [{"episode": k} for k in range(10)]
    for k, value in ((1, 0.2), (3, 0.1), (5, 0.2), (7, 0.0)):
        rows[k]["eval_success"] = value
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    far = time.monotonic() + 600
    with fitting._Watch(tmp_path, far, 0.95, False, far) as watch:
        assert watch.stop.wait(30)
    assert watch.reason.startswith("stalled")
    # At its share, a rung with a validation stops; one without goes on to the budget's end.
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"eval_success": 0.5}) + "\n")
    with fitting._Watch(tmp_path, time.monotonic(), 0.95, True, far) as watch:
        assert watch.stop.wait(30)
    assert watch.reason == "its share of the budget is spent"
    (tmp_path / "metrics.jsonl").write_text("")
    with fitting._Watch(tmp_path, time.monotonic(), 0.95, True, time.monotonic() + 3) as watch:
        assert not watch.stop.wait(1.5)  # no validation yet: not stopped at the share
        assert watch.stop.wait(30)
    assert watch.reason == fitting.BUDGET_SPENT
