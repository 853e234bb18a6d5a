"""Load generator for ``urplanner bench service``: PlanToPose round trips from C clients.

Run by the benchmark as ``python -m urplanner_ros.bench.client GOALS.json OUT.json`` with
the workspace sourced. Each client is an rclpy client in its own thread and sends its share
of the requests back to back (the clients share one node, spun by one executor in a thread
of its own); the round trip is timed from ``call_async`` to the response. A request without a
response within ``--timeout`` counts as dropped. The clock (wall and CPU time of the
process, all clients) starts once every client has found the service: discovering a new
node takes ~0.5–3 s here, which would otherwise count as time the service took.
``--requests 0`` only waits until the service is up.

Each request waits on an event the future's done callback sets.
``Executor.spin_until_future_complete`` is not used: in rclpy
7.1.6 every wait iteration adds one more done callback to the future, each becomes an
executor task when it completes, and the executor's task list grew by 3 per request (never
emptied); a client's CPU time per request rose from 4 ms to 37 ms over 400 requests here,
and its round trips with it, so the load generator measured itself.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.client import Client
from rclpy.executors import SingleThreadedExecutor

from urplanner_msgs_py.srv import PlanToPose
from urplanner_ros.conversions import matrix_to_pose
from urplanner_ros.planner_server import SERVICE_QOS

#: Longest wait (s) of the clients for each other before the timed requests.
READY_WAIT_S = 90.0


def _requests(data: dict) -> list[PlanToPose.Request]:
    out = []
    for base_T_goal in data["goals"]:
        goal = PoseStamped()
        goal.header.frame_id = data["frame"]
        goal.pose = matrix_to_pose(np.array(base_T_goal))
        req = PlanToPose.Request(goal=goal)
        req.start_state.name = list(data["joint_names"])
        req.start_state.position = [float(v) for v in data["start"]]
        out.append(req)
    return out


def _client(
    client: Client,
    index: int,
    requests: list[PlanToPose.Request],
    timeout: float,
    rows: list[dict],
    ready: threading.Barrier | None = None,
) -> None:
    try:
        found = client.wait_for_service(timeout_sec=30.0)
        if ready is not None:  # the clock starts once every client has found the service
            if not found:
                ready.abort()
            else:
                ready.wait(READY_WAIT_S)
        if not found:
            raise RuntimeError("/urplanner/plan did not appear within 30 s")
        for k, req in enumerate(requests):
            answered = threading.Event()
            t0 = time.perf_counter()
            future = client.call_async(req)
            future.add_done_callback(lambda _future, event=answered: event.set())
            answered.wait(timeout)
            latency = time.perf_counter() - t0
            if not future.done():
                client.remove_pending_request(future)
                rows.append({"client": index, "k": k, "dropped": True, "latency": latency})
                continue
            res = future.result()
            rows.append(
                {
                    "client": index,
                    "k": k,
                    "dropped": False,
                    "latency": latency,
                    "error_code": res.error_code,
                    "planning_time": res.planning_time,
                    "used_fallback": res.used_fallback,
                    "points": len(res.trajectory.points),
                }
            )
    finally:
        client.destroy()


def main(argv: list[str] | None = None) -> None:
    """Run the clients and write their per-request rows as JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("goals", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--clients", type=int, default=1)
    parser.add_argument("--requests", type=int, default=200)
    parser.add_argument("--timeout", type=float, default=30.0)
    args = parser.parse_args(argv)
    requests = _requests(json.loads(args.goals.read_text()))
    plan = [requests[i % len(requests)] for i in range(args.requests)]
    context = rclpy.Context()
    rclpy.init(context=context)
    rows: list[dict] = []
    # The clients share one node (no parameter services or /rosout, whose entities every
    # wait of its executor would go through: the load generator shares the server's cores),
    # spun by one executor in a thread of its own.
    node = rclpy.create_node(
        "urplanner_bench_clients",
        context=context,
        start_parameter_services=False,
        enable_rosout=False,
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name="bench_clients_spin", daemon=True)
    spinner.start()

    def new_client() -> Client:
        return node.create_client(PlanToPose, "/urplanner/plan", qos_profile=SERVICE_QOS)

    try:
        # Warm-up (discovery, first-call costs) outside the timed requests.
        _client(new_client(), -1, plan[:2], args.timeout, [])
        shares = [plan[c :: args.clients] for c in range(args.clients)]
        ready = threading.Barrier(args.clients + 1)
        threads = [
            threading.Thread(
                target=_client, args=(new_client(), c, share, args.timeout, rows, ready)
            )
            for c, share in enumerate(shares)
        ]
        for t in threads:
            t.start()
        try:
            ready.wait(READY_WAIT_S)
        except threading.BrokenBarrierError:  # a client did not find the service: it raises
            pass
        t0, cpu0 = time.perf_counter(), time.process_time()
        for t in threads:
            t.join()
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    finally:
        executor.shutdown()
        spinner.join(timeout=10.0)
        node.destroy_node()
        context.try_shutdown()
    out = {"rows": rows, "wall": wall, "cpu": cpu, "clients": args.clients}
    args.out.write_text(json.dumps(out))


if __name__ == "__main__":
    main()
