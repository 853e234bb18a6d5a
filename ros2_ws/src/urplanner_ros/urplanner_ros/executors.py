"""A multi-threaded executor that hands each ready callback to its thread pool once.

rclpy 7.1 (Jazzy)'s ``MultiThreadedExecutor`` re-yields a callback task that it has already
submitted to its pool until a pool thread starts it (ros2/rclpy#1452, fixed upstream in
rclpy#1547, not in the Jazzy wheels). Meanwhile its spin thread loops without blocking,
submits the same task again and again, and holds the GIL that the pool thread needs to
start it — and with more pool threads each duplicate wakes another one. Measured on the
planner service with 8 threads, this made each plan ~35 % slower than on a
single-threaded executor.

:class:`PooledExecutor` submits a task once; while that task waits for a free thread the
spin thread sleeps briefly instead of re-submitting it, so the GIL goes to the callbacks.
Everything else — callback groups, guard conditions, shutdown — is rclpy's.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures

from rclpy.context import Context
from rclpy.executors import (
    ConditionReachedException,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    TimeoutException,
)

#: Sleep (s) of the spin thread when the only ready work is a task still queued for a thread.
QUEUED_SLEEP = 0.0005


class PooledExecutor(MultiThreadedExecutor):
    """``MultiThreadedExecutor`` without duplicate submissions (see the module docstring).

    Args:
        num_threads: threads of the pool that runs the callbacks.
        context: the rclpy context.
    """

    def __init__(self, num_threads: int = 4, *, context: Context | None = None) -> None:
        if num_threads < 1:
            self._sigint_gc = None  # what rclpy's __del__ reads on this half-built executor
            raise ValueError("PooledExecutor needs at least one thread")
        super().__init__(num_threads=max(2, num_threads), context=context)
        self._pool = ThreadPoolExecutor(num_threads, thread_name_prefix="urplanner_cb")
        self._queued: set[int] = set()
        self._queued_lock = threading.Lock()
        self._running: list[Future] = []

    def _run(self, handler: Callable[[], object]) -> None:
        with self._queued_lock:
            self._queued.discard(id(handler))
        handler()

    def _spin_once_impl(
        self,
        timeout_sec: float | None = None,
        wait_condition: Callable[[], bool] = lambda: False,
    ) -> None:
        try:
            handler, _, _ = self.wait_for_ready_callbacks(timeout_sec, None, wait_condition)
        except (
            ExternalShutdownException,
            ShutdownException,
            TimeoutException,
            ConditionReachedException,
        ):
            return
        with self._queued_lock:
            queued = id(handler) in self._queued
            if not queued:
                self._queued.add(id(handler))
        if queued:
            time.sleep(QUEUED_SLEEP)
            return
        self._running.append(self._pool.submit(self._run, handler))
        for future in self._running[:]:
            if future.done():
                self._running.remove(future)
                future.result()  # re-raise a callback's exception, as rclpy does

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop spinning, wait for the callbacks (up to ``timeout_sec``), stop the pool.

        rclpy's own wait does not see the callbacks of this pool, so they are waited for
        here: ``False`` when some were still running at the deadline (their threads are
        left to finish; queued ones are dropped)."""
        done = super().shutdown(timeout_sec)
        _, running = wait_futures(list(self._running), timeout=timeout_sec)
        done = done and not running
        self._pool.shutdown(wait=done, cancel_futures=True)
        return done
