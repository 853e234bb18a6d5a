"""The planner's /diagnostics level (issue 23: it stayed OK with 64 % of requests failed):
WARN from a quarter of the window's requests failed, ERROR from three quarters with a
minimum count, WARN/ERROR from planner workers not running or restarted in the window."""

from __future__ import annotations

import pytest

pytest.importorskip("diagnostic_msgs.msg", reason="ROS 2 wheels missing")

from urplanner_ros.diagnostics import (  # noqa: E402
    ERROR,
    MIN_REQUESTS_FOR_ERROR,
    OK,
    WARN,
    CounterWindow,
    PlanStats,
    planning_level,
)


@pytest.mark.parametrize(
    ("requests", "failed", "level", "message"),
    [
        (0, 0, OK, ""),
        (100, 24, OK, ""),
        (100, 25, WARN, "25 of 100 requests failed in the last 60 s (25 %)"),
        (25, 16, WARN, "16 of 25 requests failed in the last 60 s (64 %)"),  # the 64 %
        (100, 75, ERROR, "75 of 100 requests failed in the last 60 s (75 %)"),
        (1, 1, WARN, "1 of 1 requests failed in the last 60 s (100 %)"),  # too few for ERROR
        (MIN_REQUESTS_FOR_ERROR - 1, MIN_REQUESTS_FOR_ERROR - 1, WARN, "of 3 requests failed"),
        (MIN_REQUESTS_FOR_ERROR, MIN_REQUESTS_FOR_ERROR, ERROR, "4 of 4 requests failed"),
    ],
)
def test_failure_share_sets_the_level(requests, failed, level, message):
    got, why = planning_level(requests, failed, 2, 2, 0, 60.0)
    assert got == level
    assert message in why if message else why == ""


def test_workers_and_restarts_set_the_level():
    assert planning_level(10, 0, 1, 2, 0, 60.0) == (WARN, "1 of 2 planner workers running")
    assert planning_level(10, 0, 0, 2, 0, 60.0) == (
        ERROR,
        "no planner worker running (0 of 2)",
    )
    assert planning_level(10, 0, 2, 2, 3, 60.0) == (
        WARN,
        "3 planner worker restarts in the last 60 s",
    )
    level, why = planning_level(10, 9, 1, 2, 1, 60.0, "fallback only")
    assert level == ERROR
    assert why == (
        "9 of 10 requests failed in the last 60 s (90 %); 1 of 2 planner workers running; "
        "1 planner worker restart in the last 60 s; fallback only"
    )


def test_counts_and_restart_window():
    stats = PlanStats(window=60.0)
    for k in range(10):
        stats.add(0.1, k not in (1, 7), False, "PLANNING_FAILED: x", now=float(k))
    assert stats.counts(now=10.0) == (10, 2)
    assert stats.counts(now=65.0) == (5, 1)  # only the answers of the last 60 s
    restarts = CounterWindow(window=60.0)
    assert restarts.increase(2, now=0.0) == 0  # earlier restarts are not the window's
    assert restarts.increase(3, now=30.0) == 1
    assert restarts.increase(3, now=80.0) == 1  # the restart at 30 s is within 60 s
    assert restarts.increase(3, now=95.0) == 0
