"""``urplanner bench ed2``: variants, table formatting and the run plumbing, tiny and for real."""

from __future__ import annotations

import json

import pytest

from urplanner_core.bench import ed2_bench
from urplanner_core.bench.ed2_bench import BenchSetup, Variant, format_table
from urplanner_core.diffusion import build as build_module
from urplanner_core.diffusion.ddpm import ED2Config
from urplanner_core.training import trainer as trainer_module

TINY_AGENT = {"warmup_steps": 16, "hidden": (32, 32), "batch_size": 16}
TINY_ED2 = ED2Config(horizon=16, timesteps=5, dim=8, dim_mults=(1, 2), train_steps=5)


def _tiny(tmp_path, **kw) -> BenchSetup:
    return BenchSetup(
        episodes=4,
        max_steps=15,
        cache=tmp_path / "expert",
        ed2=TINY_ED2,
        samples=6,
        rl_rollouts=1,
        bc_train_steps=5,
        expert_period=4,
        agent_overrides=TINY_AGENT,
        **kw,
    )


@pytest.fixture
def four_areas(monkeypatch):
    """4 sub-areas instead of 25 keeps the demonstrations short."""
    real = build_module.make_demonstrations
    monkeypatch.setattr(
        build_module, "make_demonstrations", lambda *a, **kw: real(*a, per_axis=2, **kw)
    )


def test_variant_parse_and_labels():
    assert Variant.parse("e3ac") == Variant("e3ac")
    assert Variant.parse("ape2:5+dc-ed2") == Variant("ape2", 5, "dc", "ed2")
    assert Variant.parse("e3ac").label == "E3AC"
    assert Variant.parse("e3ac+bc-ed2").label == "E3AC:BC"
    assert Variant.parse("e3ac+dc-rl").label == "E3AC:DC-RL"
    assert Variant.parse("ape2:5+dc-ed2").label == "APE2:5C:DC-ED2"
    with pytest.raises(ValueError):
        Variant.parse("ape2:5+xx-ed2")
    with pytest.raises(ValueError):
        Variant.parse("ape2:5+dc-foo")


def test_format_table_bins_and_mean_min_max():
    run_a = [{"success": s} for s in (1, 1, 0, 0, 1)]
    run_b = [{"success": s} for s in (0, 0, 0, 1, 1)]
    table = format_table(
        [("X", [run_a, run_b])], episodes=5, bin_size=2, extra=[("k", ["3"])]
    ).splitlines()
    assert table[0] == "| algorithm | 1-2 | 3-4 | 5-5 | k |"
    assert table[1] == "|---|---|---|---|---|"
    # bin 1-2: 100 % and 0 %; 3-4: 0 % and 50 %; 5: 100 % both.
    assert table[2] == "| X | 50.0 [0.0, 100.0] | 25.0 [0.0, 50.0] | 100.0 [100.0, 100.0] | 3 |"
    with pytest.raises(ValueError):
        ed2_bench.bins_of(0, 2)


@pytest.mark.slow
def test_run_table_trains_every_variant_with_its_expert_data(tmp_path, four_areas, monkeypatch):
    seen = []
    original = trainer_module.sample_mixed

    def recording(interaction, em, rng, batch_size, expert_rows):
        seen.append((em.size() if em is not None else None, expert_rows))
        return original(interaction, em, rng, batch_size, expert_rows)

    monkeypatch.setattr(trainer_module, "sample_mixed", recording)
    logged = []
    variants = ["ape2:5", "ape2:5+dc-rl", "ape2:5+bc-rl", "ape2:5+dc-ed2"]
    body = ed2_bench.run_table(_tiny(tmp_path), variants, [0, 1], 2, log=logged.append)
    lines = body.splitlines()
    assert lines[0] == "| algorithm | 1-2 | 3-4 |"
    labels = [line.split(" | ")[0] for line in lines[2:6]]
    assert labels == ["| APE2:5C", "| APE2:5C:DC-RL", "| APE2:5C:BC-RL", "| APE2:5C:DC-ED2"]
    assert len(logged) == 8 and logged[0].startswith("[1/8] APE2:5C seed 0: 4 episodes")
    # One EM per source, each built once (cached) and summarized under the table.
    assert "EM ed2 k=1: 4 demonstrations" in body and "EM rl k=1: 4 demonstrations" in body
    ed2 = json.loads((tmp_path / "expert" / "ed2-k1" / "expert.json").read_text())["report"]
    assert ed2["generated"] == 6
    rl = json.loads((tmp_path / "expert" / "rl-k1" / "expert.json").read_text())["report"]
    assert rl["transitions"] > 0
    # DC-RL runs mixed the non-empty rollout memory into their batches once t >= T_B.
    assert any(size == rl["transitions"] and rows > 0 for size, rows in seen)
    # The plain and BC runs sample no expert memory.
    assert any(size is None for size, _ in seen)
    # Identical runs are read back from cache/runs, not trained again.
    assert len(list((tmp_path / "expert" / "runs").glob("*.json"))) == 8

    def no_training(*a, **kw):
        raise AssertionError("trained again")

    monkeypatch.setattr(ed2_bench, "build_trainer", no_training)
    again = ed2_bench.run_table(_tiny(tmp_path), variants, [0, 1], 2, log=lambda _: None)
    assert again == body
    with pytest.raises(AssertionError, match="trained again"):
        ed2_bench.run_table(_tiny(tmp_path), ["ape2:5"], [2], 2, log=lambda _: None)


def test_run_demos_and_stable_report_expert_cost(tmp_path, four_areas):
    setup = _tiny(tmp_path)
    body = ed2_bench.run_demos(setup, [1], [0], 4, log=lambda _: None).splitlines()
    assert body[0].startswith("| algorithm | 1-4 | demonstrations | ED2 kept | coverage |")
    assert body[2].startswith("| APE2:5C:DC-ED2, k = 1 |")
    assert "| 4 | " in body[2] and "/6 |" in body[2]
    report = json.loads((tmp_path / "expert" / "ed2-k1" / "expert.json").read_text())["report"]
    cost = ed2_bench.build_cost_s(report)
    assert cost == pytest.approx(
        report["demos_s"] + report["ed2_train_s"] + report["ed2_sample_s"] + report["verify_s"]
    )
    assert cost > 0
    # 4 episodes cannot reach a rolling-100 success: the row says so, with the build cost.
    stable = ed2_bench.run_stable(setup, [0], log=lambda _: None).splitlines()
    assert "not reached in 4" in stable[2] and f"| {cost:.0f} s |" in stable[2]
