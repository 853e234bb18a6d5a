"""The demo's two summary lines: fallback answers of the task executive, long re-plans."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from urplanner_ros.demo import REPLAN_MOTION_LIMIT, demo_counts


@dataclass
class _Traj:
    topic: str
    duration: float


@dataclass
class _Analysis:
    trajectories: list[_Traj]


def test_counts_fallback_goals_and_long_replans(tmp_path: Path):
    results = tmp_path / "executive.jsonl"
    rows = [
        {"goal": 0, "code": "SUCCESS", "fallback": False},
        {"goal": 1, "code": "SUCCESS", "fallback": True},
        {"goal": 2, "code": "PLANNING_FAILED", "executed": False},
    ]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    plans = [
        _Traj("/replanner/planned_trajectory", 0.8),
        _Traj("/replanner/planned_trajectory", REPLAN_MOTION_LIMIT + 0.5),
        _Traj("/urplanner/planned_trajectory", 9.0),  # the service's plans do not count
    ]
    executive, replanner = demo_counts(results, _Analysis(plans))
    assert executive == "task executive: 3 goals, 1 answered by the fallback, 1 not planned"
    assert replanner.startswith("replanner: 2 plans, 1 with 2 s of motion or more")
    assert "(longest 2.50 s)" in replanner


def test_counts_say_what_is_missing(tmp_path: Path):
    executive, replanner = demo_counts(tmp_path / "missing.jsonl", _Analysis([]))
    assert executive.startswith("task executive: no results")
    assert replanner == "replanner: no plans recorded"
