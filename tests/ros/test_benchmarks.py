"""The ROS benchmarks (``urplanner_ros.bench``): registered by the core CLI, and
``urplanner bench replanner``'s statistics (the ROS runs themselves are benchmarks, not
tests)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("urplanner_ros.bench", reason="urplanner_ros not importable")

from urplanner_core.cli import build_parser  # noqa: E402
from urplanner_ros.bench import replanner, service  # noqa: E402
from urplanner_ros.bench.replanner import (  # noqa: E402
    COMMAND_TOPIC,
    PLAN_TOPIC,
    format_report,
    rate_stats,
)


def test_the_core_cli_runs_the_ros_benchmarks():
    parser = build_parser()
    args = parser.parse_args(["bench", "service", "--goals", "3", "--clients", "1"])
    assert args.func is service.run and args.goals == 3 and args.clients == "1"
    args = parser.parse_args(["bench", "replanner", "--rates", "20"])
    assert args.func is replanner.run and args.rates == "20"


def test_rate_stats_of_a_steady_stream_and_of_one_with_a_stall():
    steady = list(np.arange(0.0, 10.0, 0.02))
    s = rate_stats(steady)
    assert s["messages"] == 500
    assert s["rate"] == pytest.approx(50.0, rel=1e-9)
    assert s["worst"] == pytest.approx(50.0, abs=1.0)
    assert s["max_gap"] == pytest.approx(0.02) and s["p99_gap"] == pytest.approx(0.02)
    stalled = [t for t in steady if not 4.0 < t < 4.5]  # half a second without commands
    s = rate_stats(stalled)
    assert s["max_gap"] == pytest.approx(0.5, abs=1e-6)
    assert s["worst"] <= 26.0 < s["rate"]
    assert rate_stats([1.0])["rate"] == 0.0


def test_report_has_one_row_per_rate():
    topics = {COMMAND_TOPIC: list(np.arange(0.0, 5.0, 0.01)), PLAN_TOPIC: [0.5, 1.5, 2.5]}
    report = format_report({100.0: topics}, 5.0)
    row = report.splitlines()[-1]
    assert row.startswith("| 100 | 500 | 100.0 | 100 |") and row.endswith("| 0.6 |")
