"""PooledExecutor: concurrent slow callbacks, a responsive timer, each task run once."""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.executors", reason="urplanner_ros not built")

from rclpy.callback_groups import (  # noqa: E402
    MutuallyExclusiveCallbackGroup,
    ReentrantCallbackGroup,
)
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from urplanner_ros.executors import PooledExecutor  # noqa: E402

#: The slow callbacks wait at most this long for each other and for a timer tick; with a
#: working executor they return as soon as both happened (milliseconds), never by timeout.
WAIT_S = 20.0


@pytest.fixture()
def served():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("pooled_executor_test_server", context=ctx)
    calls: list[tuple[float, float]] = []
    lock = threading.Lock()
    started = []
    all_started = threading.Event()
    ticked_meanwhile = threading.Event()

    def slow(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        # Each call blocks until all three run at once and the timer in the other group
        # ticked while they did: a serializing executor or a blocked timer never gets
        # there, and the call answers False after WAIT_S.
        t_start = time.monotonic()
        with lock:
            started.append(t_start)
            if len(started) == 3:
                all_started.set()
        response.success = all_started.wait(WAIT_S) and ticked_meanwhile.wait(WAIT_S)
        with lock:
            calls.append((t_start, time.monotonic()))
        return response

    def tick() -> None:
        if all_started.is_set():
            ticked_meanwhile.set()

    node.create_service(Trigger, "slow", slow, callback_group=ReentrantCallbackGroup())
    node.create_timer(0.02, tick, MutuallyExclusiveCallbackGroup())
    executor = PooledExecutor(4, context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    client_node = rclpy.create_node("pooled_executor_test_client", context=ctx)
    client_exec = SingleThreadedExecutor(context=ctx)
    client_exec.add_node(client_node)
    client = client_node.create_client(Trigger, "slow")
    assert client.wait_for_service(timeout_sec=10.0)
    yield {"client": client, "exec": client_exec, "calls": calls}
    client_exec.shutdown()
    assert executor.shutdown(timeout_sec=5.0)
    client_node.destroy_node()
    node.destroy_node()
    ctx.try_shutdown()
    spinner.join(timeout=5.0)


def test_slow_callbacks_run_side_by_side_and_the_timer_keeps_ticking(served):
    futures = [served["client"].call_async(Trigger.Request()) for _ in range(3)]
    deadline = time.monotonic() + 3 * WAIT_S + 10.0
    while not all(f.done() for f in futures) and time.monotonic() < deadline:
        served["exec"].spin_once(timeout_sec=0.05)
    assert all(f.done() for f in futures)
    # All three were running at once and the 50 Hz timer in its own group ticked while
    # they did (each call answers True only then) ...
    assert all(f.result().success for f in futures)
    # ... their run intervals overlap ...
    calls = served["calls"]
    assert max(start for start, _ in calls) < min(end for _, end in calls)
    # ... and each request ran exactly once (no duplicate submission of a queued task).
    assert len(calls) == 3


def test_invalid_thread_count():
    with pytest.raises(ValueError, match="at least one thread"):
        PooledExecutor(0)
