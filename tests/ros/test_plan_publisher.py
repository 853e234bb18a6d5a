"""PlanPublisher: every trajectory while subscribed, the latest plan's markers throttled,
errors reported without stopping the thread, a clean close."""

from __future__ import annotations

import threading
import time

import pytest

pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.plan_publisher", reason="urplanner_ros not built")

from urplanner_ros.plan_publisher import PlanPublisher  # noqa: E402

#: Upper bound on waits for the thread (it answers within milliseconds when it works).
WAIT_S = 20.0


class Sink:
    """Records what the publisher sends, with the time of each marker publication."""

    def __init__(self, subscribed: bool = True) -> None:
        self.subscribed = subscribed
        self.trajectories: list[object] = []
        self.markers: list[tuple[float, object]] = []
        self.changed = threading.Condition()

    def trajectory(self, msg: object) -> None:
        with self.changed:
            self.trajectories.append(msg)
            self.changed.notify_all()

    def marker(self, plan: object) -> None:
        with self.changed:
            self.markers.append((time.monotonic(), plan))
            self.changed.notify_all()

    def wait_for(self, condition) -> bool:
        with self.changed:
            return self.changed.wait_for(condition, WAIT_S)


def _publisher(sink: Sink, period: float, **kwargs) -> PlanPublisher:
    return PlanPublisher(
        sink.trajectory, lambda: sink.subscribed, sink.marker, marker_period=period, **kwargs
    )


def test_every_trajectory_goes_out_in_order_and_the_latest_markers_last():
    sink = Sink()
    pub = _publisher(sink, period=0.5)
    try:
        t0 = time.monotonic()
        for k in range(20):
            pub.add(f"trajectory {k}", f"plan {k}")
        added = time.monotonic() - t0
        assert sink.wait_for(lambda: len(sink.trajectories) == 20)
        assert sink.trajectories == [f"trajectory {k}" for k in range(20)]
        assert sink.wait_for(lambda: sink.markers and sink.markers[-1][1] == "plan 19")
        time.sleep(0.6)  # one more period: nothing else is due
        published = [plan for _, plan in sink.markers]
        assert published[-1] == "plan 19"
        # Throttled: one array per started period of the burst, never two within one.
        assert len(published) <= 2 + int(added / 0.5)
        stamps = [t for t, _ in sink.markers]
        assert all(b - a >= 0.5 for a, b in zip(stamps, stamps[1:], strict=False))
    finally:
        assert pub.close()


def test_no_trajectory_without_a_subscriber_but_the_markers_still():
    sink = Sink(subscribed=False)
    pub = _publisher(sink, period=0.0)
    try:
        pub.add("trajectory", "plan")
        assert sink.wait_for(lambda: sink.markers)
        assert sink.trajectories == []
        sink.subscribed = True
        pub.add("trajectory 2", "plan 2")
        assert sink.wait_for(lambda: sink.trajectories == ["trajectory 2"])
    finally:
        assert pub.close()


def test_a_failing_publish_is_reported_and_the_next_plan_goes_out():
    sink = Sink()
    seen: list[BaseException] = []

    def flaky(msg: object) -> None:
        if msg == "bad":
            raise RuntimeError("publisher destroyed")
        sink.trajectory(msg)

    pub = PlanPublisher(flaky, lambda: True, sink.marker, marker_period=0.0, on_error=seen.append)
    try:
        pub.add("bad", "plan 1")
        pub.add("good", "plan 2")
        assert sink.wait_for(lambda: sink.trajectories == ["good"])
        assert pub.failures == 1 and "publisher destroyed" in str(seen[0])
    finally:
        assert pub.close()


def test_close_ends_the_thread_and_later_plans_are_ignored():
    sink = Sink()
    pub = _publisher(sink, period=0.0)
    assert pub.close()
    pub.add("late", "late plan")
    time.sleep(0.05)
    assert sink.trajectories == [] and sink.markers == []
    with pytest.raises(ValueError, match="marker_period"):
        _publisher(sink, period=-1.0)
