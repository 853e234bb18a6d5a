"""The ROS benchmarks (``urplanner_ros.bench``): registered by the core CLI, and
``urplanner bench replanner``'s statistics (the ROS runs themselves are benchmarks, not
tests)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("urplanner_ros.bench", reason="urplanner_ros not importable")

from urplanner_core.cli import build_parser  # noqa: E402
from urplanner_core.errors import UserError  # noqa: E402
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


def test_service_report_compares_each_row_with_the_one_client_p50():
    one = [{"dropped": False, "latency": 0.010, "error_code": 1, "planning_time": 0.005}] * 10
    eight = [{"dropped": False, "latency": 0.030, "error_code": 1, "planning_time": 0.01}] * 9
    eight.append({"dropped": True, "latency": 30.0})
    rows = {1: {"rows": one, "wall": 0.1}, 8: {"rows": eight, "wall": 0.1}}
    pipe = {"policy": "default", "times": [0.005], "success": 1, "fallback": 0}
    pipe.update(tcp=[0.8], clearance=[0.1])
    rrt = {"times": [0.1], "success": 1, "tcp": [1.0], "clearance": [0.1]}
    report = service.format_report(1, 10, rows, pipe, rrt, 2)
    assert "plans in 2 worker processes" in report
    assert "| 1 | 10.0 | 10.0 | 10.0 | 0 | 0 | 100.0 | 5.0 | - |" in report
    assert "| 8 | 30.0 | 30.0 | 30.0 | 1 | 0 | 90.0 | 10.0 | - |" in report
    assert "8 clients: p50 3.0x and p99 3.0x the 1-client p50." in report
    # With the CPU accounting: the client's per timed request, the server's and workers'
    # per request of the run (2 warm-up requests included).
    rows[1].update(cpu=0.05, server_cpu=0.024, workers_cpu=0.06)
    report = service.format_report(1, 10, rows, pipe, rrt, 2)
    assert "| 1 | 10.0 | 10.0 | 10.0 | 0 | 0 | 100.0 | 5.0 | 5.0 / 2.0 / 5.0 |" in report


def test_process_cpu_counts_a_process_and_its_children_apart():
    burn = (
        "import time, sys\n"
        "while time.process_time() < 0.3: pass\n"
        "print('done', flush=True); sys.stdin.read()\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", burn], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout.readline().strip() == "done"
        own, children = service.process_cpu(os.getpid())
        assert own > 0.0 and children >= 0.25
        child_own, grandchildren = service.process_cpu(child.pid)
        assert child_own >= 0.25 and grandchildren == 0.0
    finally:
        child.communicate("")
    assert all(v != v for v in service.process_cpu(child.pid))  # exited: nan


def test_service_bench_refuses_bad_client_and_worker_counts():
    parser = build_parser()
    for argv, match in (
        (["--clients", "1,x"], "comma-separated integers"),
        (["--clients", "0,8"], ">= 1"),
        (["--workers", "-1"], "--workers must be >= 0"),
    ):
        args = parser.parse_args(["bench", "service", *argv])
        with pytest.raises(UserError, match=match):
            service.run(args)
