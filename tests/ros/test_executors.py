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

SLOW_S = 0.4


@pytest.fixture()
def served():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("pooled_executor_test_server", context=ctx)
    calls: list[float] = []
    ticks: list[float] = []
    lock = threading.Lock()

    def slow(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with lock:
            calls.append(time.monotonic())
        time.sleep(SLOW_S)
        response.success = True
        return response

    node.create_service(Trigger, "slow", slow, callback_group=ReentrantCallbackGroup())
    node.create_timer(
        0.02, lambda: ticks.append(time.monotonic()), MutuallyExclusiveCallbackGroup()
    )
    executor = PooledExecutor(4, context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    client_node = rclpy.create_node("pooled_executor_test_client", context=ctx)
    client_exec = SingleThreadedExecutor(context=ctx)
    client_exec.add_node(client_node)
    client = client_node.create_client(Trigger, "slow")
    assert client.wait_for_service(timeout_sec=10.0)
    yield {"client": client, "exec": client_exec, "calls": calls, "ticks": ticks}
    client_exec.shutdown()
    assert executor.shutdown(timeout_sec=5.0)
    client_node.destroy_node()
    node.destroy_node()
    ctx.try_shutdown()
    spinner.join(timeout=5.0)


def test_slow_callbacks_run_side_by_side_and_the_timer_keeps_ticking(served):
    t0 = time.monotonic()
    futures = [served["client"].call_async(Trigger.Request()) for _ in range(3)]
    deadline = t0 + 10.0
    while not all(f.done() for f in futures) and time.monotonic() < deadline:
        served["exec"].spin_once(timeout_sec=0.05)
    elapsed = time.monotonic() - t0
    assert all(f.done() and f.result().success for f in futures)
    # Three 0.4 s callbacks overlapped (serially they would take 1.2 s) ...
    assert elapsed < 3 * SLOW_S
    # ... each request ran exactly once (no duplicate submission of a queued task) ...
    assert len(served["calls"]) == 3
    # ... and the 50 Hz timer in its own group was not blocked meanwhile.
    during = [t for t in served["ticks"] if t0 <= t <= t0 + elapsed]
    assert len(during) >= 0.5 * elapsed / 0.02


def test_invalid_thread_count():
    with pytest.raises(ValueError, match="at least one thread"):
        PooledExecutor(0)
