"""``/diagnostics`` (diagnostic_msgs/DiagnosticArray) of the planner and the replanner.

Both publish once per ``diagnostics_period`` on the absolute ``/diagnostics`` topic, as
diagnostic_updater does (so a ``diagnostic_aggregator`` and ``rqt_robot_monitor`` see every
namespaced node there); each status is named ``<node's fully qualified name>: <what>`` and
carries the robot's name as ``hardware_id``.

:class:`PlanStats` keeps the planner's recent answers (a sliding window of
``window`` seconds): requests per second, learned vs fallback share, p50/p95 planning time
and the last error. :class:`RateStats` counts the replanner's steps for the rate it holds.

The planner's level is :func:`planning_level`'s (a pure function of the window's counts):
WARN when at least :data:`WARN_FAILED_SHARE` of the window's requests failed, ERROR at
:data:`ERROR_FAILED_SHARE` with at least :data:`MIN_REQUESTS_FOR_ERROR` requests (one
failure of one is a WARN); WARN for planner workers not running or restarted within the
window (:class:`CounterWindow`), ERROR when none runs; WARN when only the fallback plans.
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
#: Share of the window's requests failed from which the planner's status is WARN ...
WARN_FAILED_SHARE = 0.25
#: ... and ERROR, once the window holds at least MIN_REQUESTS_FOR_ERROR requests.
ERROR_FAILED_SHARE = 0.75
MIN_REQUESTS_FOR_ERROR = 4


def planning_level(
    requests: int,
    failed: int,
    workers_running: int,
    workers: int,
    restarts: int,
    window: float,
    policy_note: str = "",
) -> tuple[bytes, str]:
    """The planner's diagnostic level and why (``""`` when OK), from the window's counts:
    ``requests`` answered and ``failed`` of them, planner workers running of ``workers``,
    worker ``restarts`` within the ``window`` (s), and the note why no learned policy plans
    (module docstring). The worst reason sets the level; the message lists every reason."""
    level, reasons = OK, []

    def worse(new: bytes, why: str) -> None:
        nonlocal level
        level = max(level, new)
        reasons.append(why)

    share = failed / requests if requests else 0.0
    if requests and share >= WARN_FAILED_SHARE:
        error = share >= ERROR_FAILED_SHARE and requests >= MIN_REQUESTS_FOR_ERROR
        worse(
            ERROR if error else WARN,
            f"{failed} of {requests} requests failed in the last {window:g} s "
            f"({100 * share:.0f} %)",
        )
    if workers and workers_running == 0:
        worse(ERROR, f"no planner worker running (0 of {workers})")
    elif workers_running < workers:
        worse(WARN, f"{workers_running} of {workers} planner workers running")
    if restarts:
        worse(WARN, f"{restarts} planner worker restart{'s' * (restarts != 1)} in the last "
              f"{window:g} s")  # fmt: skip
    if policy_note:
        worse(WARN, policy_note)
    return level, "; ".join(reasons)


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

    def counts(self, now: float | None = None) -> tuple[int, int]:
        """Requests answered in the window and how many of them failed."""
        now = time.monotonic() if now is None else now
        with self._lock:
            recent = [r for r in self._recent if r[0] >= now - self.window]
        return len(recent), sum(not r[2] for r in recent)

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


class CounterWindow:
    """How much a cumulative counter (e.g. worker restarts) grew over the last ``window`` s,
    from the values it is sampled with (thread-safe)."""

    def __init__(self, window: float = 60.0) -> None:
        self.window = window
        self._samples: collections.deque[tuple[float, int]] = collections.deque()
        self._lock = threading.Lock()

    def increase(self, value: int, now: float | None = None) -> int:
        """Record ``value`` now; its increase since the oldest sample within the window
        (0 for the first sample)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._samples.append((now, int(value)))
            while len(self._samples) > 1 and self._samples[1][0] <= now - self.window:
                self._samples.popleft()
            return int(value) - self._samples[0][1]
