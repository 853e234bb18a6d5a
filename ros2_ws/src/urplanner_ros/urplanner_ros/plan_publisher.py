"""The planner's answered plans on their topics, from a thread of their own.

:class:`PlanPublisher` takes each answered plan (its trajectory message, TCP path and goal)
and, on its own thread:

* publishes the trajectory while the trajectory topic has a subscriber (the topic is
  volatile: a message no one is matched to reaches no one), every plan in order;
* publishes the markers of the latest plan at most every ``marker_period`` seconds. A
  marker array replaces the previous one's display, so under a burst of answers only the
  latest plan's markers are built; the latest plan's always go out, at the latest one
  period after its answer.

Publishing from this thread, not from an executor callback, keeps each answer from waking
the executor (rclpy 7.1 rebuilds its wait set, ~0.3 ms for the planner node, on every wake,
and a callback wakes it three times) and takes the message building off the threads that
answer requests. rclpy publishers may be called from any thread.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

#: Seconds between two marker arrays of plans (RViz redraws at ~30 Hz; 10 Hz of new plans
#: is more than a person follows).
MARKER_PERIOD = 0.1

Trajectory = TypeVar("Trajectory")
Markers = TypeVar("Markers")


class PlanPublisher(Generic[Trajectory, Markers]):
    """Publishes answered plans from its own thread (see the module docstring).

    Args:
        publish_trajectory: sends a trajectory message.
        has_subscribers: whether the trajectory topic has a subscriber now.
        publish_markers: builds and sends the markers of a plan from what :meth:`add` got.
        marker_period: least seconds between two marker publications.
        on_error: told of an exception a publish callable raised (the thread goes on
            with the next plan).
        name: the thread's name.
    """

    def __init__(
        self,
        publish_trajectory: Callable[[Trajectory], None],
        has_subscribers: Callable[[], bool],
        publish_markers: Callable[[Markers], None],
        marker_period: float = MARKER_PERIOD,
        on_error: Callable[[BaseException], None] | None = None,
        name: str = "plan_publisher",
    ) -> None:
        if marker_period < 0:
            raise ValueError(f"marker_period must be >= 0, got {marker_period}")
        self._publish_trajectory = publish_trajectory
        self._has_subscribers = has_subscribers
        self._publish_markers = publish_markers
        self._period = marker_period
        self._cond = threading.Condition()
        self._trajectories: collections.deque = collections.deque()
        self._markers: Markers | None = None
        self._has_markers = False
        self._closed = False
        self._last_markers = -float("inf")
        self._on_error = on_error
        self.failures = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def add(self, trajectory: Trajectory, markers: Markers) -> None:
        """Queue an answered plan: its trajectory message and what its markers are built of.
        Returns at once; ignored once closed."""
        with self._cond:
            if self._closed:
                return
            self._trajectories.append(trajectory)
            self._markers, self._has_markers = markers, True
            self._cond.notify()

    def close(self, timeout: float = 2.0) -> bool:
        """Stop the thread (plans still queued are dropped); ``False`` if it did not end
        within ``timeout`` s (it is a daemon thread and publishes nothing more)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _next(self) -> tuple[list[Trajectory], Markers | None, bool] | None:
        """Wait for work: the trajectories queued, and the latest markers once they are
        due (``None`` once closed)."""
        with self._cond:
            while True:
                if self._closed:
                    return None
                trajectories = list(self._trajectories)
                self._trajectories.clear()
                wait = self._last_markers + self._period - time.monotonic()
                if self._has_markers and wait <= 0:
                    markers, self._markers, self._has_markers = self._markers, None, False
                    return trajectories, markers, True
                if trajectories:
                    return trajectories, None, False
                self._cond.wait(wait if self._has_markers else None)

    def _run(self) -> None:
        while (work := self._next()) is not None:
            trajectories, markers, due = work
            if trajectories and self._call(lambda _: self._has_subscribers(), None):
                for trajectory in trajectories:
                    self._call(self._publish_trajectory, trajectory)
            if due:
                self._last_markers = time.monotonic()
                self._call(self._publish_markers, markers)

    def _call(self, fn: Callable[[object], object], arg: object) -> object:
        """``fn(arg)``; ``None`` if it raised (counted and reported)."""
        try:
            return fn(arg)
        except Exception as exc:  # e.g. a publisher being destroyed: go on with the others
            self.failures += 1
            if self._on_error is not None:
                self._on_error(exc)
            return None
