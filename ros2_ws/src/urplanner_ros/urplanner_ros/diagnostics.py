"""``/diagnostics`` (diagnostic_msgs/DiagnosticArray) of the planner and the replanner.

Both publish once per ``diagnostics_period`` on the absolute ``/diagnostics`` topic, as
diagnostic_updater does (so a ``diagnostic_aggregator`` and ``rqt_robot_monitor`` see every
namespaced node there); each status is named ``<node's fully qualified name>: <what>`` and
carries the robot's name as ``hardware_id``.

:class:`PlanStats` keeps the planner's recent answers (a sliding window of
``window`` seconds): requests per second, learned vs fallback share, p50/p95 planning time
and the last error. :class:`RateStats` counts the replanner's steps for the rate it holds.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Mapping

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

#: The topic (absolute, the ROS convention).
TOPIC = "/diagnostics"
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def status(
    node: Node, what: str, hardware_id: str, level: bytes, message: str, values: Mapping
) -> DiagnosticStatus:
    """One DiagnosticStatus named after ``node``; values are shown with ``str``."""
    return DiagnosticStatus(
        level=level,
        name=f"{node.get_fully_qualified_name()}: {what}",
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )


def publish(node: Node, publisher: object, statuses: list[DiagnosticStatus]) -> None:
    """Publish ``statuses`` as one stamped DiagnosticArray."""
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = node.get_clock().now().to_msg()
    publisher.publish(msg)


class PlanStats:
    """The planner's answers of the last ``window`` s (thread-safe).

    Args:
        window: seconds of answers the rates, shares and percentiles cover.
    """

    def __init__(self, window: float = 60.0) -> None:
        self.window = window
        self._lock = threading.Lock()
        # (time, planning time, success, used fallback)
        self._recent: collections.deque[tuple[float, float, bool, bool]] = collections.deque()
        self.total = 0
        self.last_error = ""
        self._last_error_time: float | None = None

    def add(
        self,
        planning_time: float,
        success: bool,
        used_fallback: bool,
        error: str = "",
        now: float | None = None,
    ) -> None:
        """Record one answer (``error``: its code and message when it failed)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._recent.append((now, planning_time, success, used_fallback))
            self.total += 1
            if not success:
                self.last_error, self._last_error_time = error, now

    def values(self, now: float | None = None) -> dict[str, str]:
        """The window's statistics as diagnostic key → value."""
        now = time.monotonic() if now is None else now
        with self._lock:
            while self._recent and self._recent[0][0] < now - self.window:
                self._recent.popleft()
            recent = list(self._recent)
            last_error, last_time = self.last_error, self._last_error_time
        n = len(recent)
        out = {
            "requests (total)": str(self.total),
            f"requests/s ({self.window:g} s)": f"{n / self.window:.3f}",
        }
        if n:
            times = np.array([r[1] for r in recent]) * 1e3
            ok = [r for r in recent if r[2]]
            out["learned share"] = f"{sum(not r[3] for r in ok) / n:.2f}"
            out["fallback share"] = f"{sum(r[3] for r in ok) / n:.2f}"
            out["failed share"] = f"{(n - len(ok)) / n:.2f}"
            out["planning time p50 (ms)"] = f"{np.percentile(times, 50):.1f}"
            out["planning time p95 (ms)"] = f"{np.percentile(times, 95):.1f}"
        out["last error"] = last_error or "none"
        if last_time is not None:
            out["last error age (s)"] = f"{now - last_time:.1f}"
        return out


class RateStats:
    """Times of the last ``window`` s of events (e.g. replanner steps): the rate held."""

    def __init__(self, window: float = 5.0) -> None:
        self.window = window
        self._times: collections.deque[float] = collections.deque()
        self._lock = threading.Lock()

    def tick(self, now: float | None = None) -> None:
        """Count one event."""
        with self._lock:
            self._times.append(time.monotonic() if now is None else now)

    def rate(self, now: float | None = None) -> float:
        """Events per second over the window (over the time since the first, if shorter)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            while self._times and self._times[0] < now - self.window:
                self._times.popleft()
            if len(self._times) < 2:
                return 0.0
            span = min(self.window, now - self._times[0])
            return (len(self._times) - 1) / span if span > 0 else 0.0
