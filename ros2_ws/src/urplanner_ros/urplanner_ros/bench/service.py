"""``urplanner bench service``: round-trip latency of ``/urplanner/plan`` vs planning time.

In one run, on the same goals (seeded samples of the scene's target region, from the
scene's start configuration):

1. the in-process :class:`~urplanner_core.planning.pipeline.PlanningPipeline` (what the
   node runs per request: rollout, verification, timing, exact check);
2. the classical baseline, IK + OMPL RRTConnect, with its TCP length and exact clearance;
3. the service: ``planner_server`` as a subprocess with ``--workers`` planner processes
   (default one per core), then a load generator (:mod:`urplanner_ros.bench.client`) with
   1 client and with C concurrent clients; the report compares each row's p50 and p99 with
   the 1-client p50 of the same run.

This module imports no ROS (the ``urplanner`` CLI registers it without loading rclpy): the
ROS half runs in subprocesses of the sourced workspace's Python (``python -m
urplanner_ros.…``), with this process's own ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.errors import UserError
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.execution.planner_pool import default_workers
from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner
from urplanner_core.planning.pipeline import PlanningPipeline, PlanningRequest
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import Scene, load_scene
from urplanner_core.verify import check_path


def ros_env() -> dict[str, str]:
    """This process's environment for ROS subprocesses: loopback discovery, own domain.

    Raises :class:`UserError` when the workspace is not sourced (the ROS halves of the
    benchmarks run as ``python -m urplanner_ros.…`` and need the messages package).
    """
    if importlib.util.find_spec("urplanner_msgs_py") is None:
        raise UserError("the ROS workspace is not sourced: source ros2_ws/install/setup.bash")
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 80 + 12))
    return env


def stop_process(proc: subprocess.Popen) -> None:
    """SIGINT (a node's clean shutdown), then SIGKILL after 10 s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def process_cpu(pid: int) -> tuple[float, float]:
    """CPU seconds (user + system) of process ``pid`` itself and of its live descendants
    together, from ``/proc`` (Linux; ``nan`` elsewhere or once ``pid`` has exited)."""
    proc = Path("/proc")
    try:
        ticks = os.sysconf("SC_CLK_TCK")
        stats = {}
        for entry in proc.iterdir():
            if entry.name.isdigit():
                try:
                    # The fields after the command name, which may hold spaces.
                    fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                except OSError:  # exited meanwhile
                    continue
                stats[int(entry.name)] = (int(fields[1]), int(fields[11]) + int(fields[12]))
    except (OSError, ValueError):
        return math.nan, math.nan
    if pid not in stats:
        return math.nan, math.nan
    family, total, grew = {pid}, 0, True
    while grew:
        grew = False
        for child, (parent, _) in stats.items():
            if parent in family and child not in family:
                family.add(child)
                grew = True
    for member in family - {pid}:
        total += stats[member][1]
    return stats[pid][1] / ticks, total / ticks


def sample_goals(scene: Scene, n: int, seed: int) -> np.ndarray:
    """``(n, 4, 4)`` goals in the base frame from the scene's target region."""
    positions, rotations = scene.target_region.sample(np.random.default_rng(seed), n)
    return scene.goal_in_base(positions, rotations)


def percentiles(values: list[float]) -> tuple[float, float, float]:
    """p50, p95, p99 of ``values`` (ms); NaN for none."""
    if not values:
        return (float("nan"),) * 3
    p = np.percentile(np.asarray(values) * 1e3, [50, 95, 99])
    return float(p[0]), float(p[1]), float(p[2])


def run_in_process(scene: Scene, policy: str, goals: np.ndarray) -> dict[str, object]:
    """The pipeline on every goal: planning times, successes, TCP lengths, clearances."""
    pipe = PlanningPipeline(scene, policy)
    pipe.warm_up()
    times, lengths, clearances, fallback, ok = [], [], [], 0, 0
    with frozen_heap():  # as planner_server runs
        for goal in goals:
            res = pipe.plan(PlanningRequest(goal, scene.start_configuration))
            times.append(res.planning_time)
            if res.success:
                ok += 1
                fallback += res.used_fallback
                lengths.append(res.path_length)
                clearances.append(res.min_clearance)
    return {
        "policy": pipe.default_policy or "none",
        "times": times,
        "success": ok,
        "fallback": fallback,
        "tcp": lengths,
        "clearance": clearances,
    }


def run_rrtconnect(scene: Scene, goals: np.ndarray, seed: int) -> dict[str, object]:
    """IK + RRTConnect on every goal (GC includes IK), TCP length and exact clearance."""
    planner = OmplPlanner(OmplConfig(algorithm="rrtconnect"))
    rng = np.random.default_rng(seed)
    times, lengths, clearances, ok = [], [], [], 0
    for goal in goals:
        res = planner.plan(scene, goal, scene.start_configuration, rng)
        times.append(res.planning_time)
        if res.success:
            exact = check_path(scene, res.path.positions, 0.02)
            if exact.min_distance > 0:
                ok += 1
                lengths.append(res.path.tcp_length(scene))
                clearances.append(exact.min_distance)
    return {"times": times, "success": ok, "tcp": lengths, "clearance": clearances}


def run_service(
    scene_name: str,
    policy: str,
    goals: np.ndarray,
    scene: Scene,
    requests: int,
    clients: list[int],
    workers: int,
) -> dict[int, dict[str, object]]:
    """Start planner_server, run the load generator per client count, stop the server."""
    env = ros_env()
    tmp = Path(tempfile.mkdtemp(prefix="urplanner_bench_service_"))
    (tmp / "goals.json").write_text(
        json.dumps(
            {
                "frame": scene.robot.base_frame,
                "joint_names": list(scene.robot.joint_names),
                "start": scene.start_configuration.tolist(),
                "goals": goals.tolist(),
            }
        )
    )
    server_cmd = [sys.executable, "-m", "urplanner_ros.planner_server", "--ros-args"]
    server_cmd += ["-p", f"scene:={scene_name}", "-p", f"policy:={policy}"]
    server_cmd += ["-p", f"workers:={workers}"]
    server_cmd += ["--log-level", "warn"]
    server = subprocess.Popen(server_cmd, env=env)
    out: dict[int, dict[str, object]] = {}
    try:
        # Until the service is up (the server's start-up is not counted as a client run's).
        probe = [sys.executable, "-m", "urplanner_ros.bench.client", str(tmp / "goals.json")]
        probe += [str(tmp / "probe.json"), "--clients", "1", "--requests", "0"]
        subprocess.run(probe, env=env, check=True, timeout=600)
        for c in clients:
            result_path = tmp / f"clients_{c}.json"
            cmd = [sys.executable, "-m", "urplanner_ros.bench.client", str(tmp / "goals.json")]
            cmd += [str(result_path), "--clients", str(c), "--requests", str(requests)]
            before = process_cpu(server.pid)
            subprocess.run(cmd, env=env, check=True, timeout=1800)
            out[c] = json.loads(result_path.read_text())
            # The server's and its workers' CPU over the client run (the client process's
            # start-up and warm-up requests included: a little more than the timed part).
            after = process_cpu(server.pid)
            out[c]["server_cpu"] = after[0] - before[0]
            out[c]["workers_cpu"] = after[1] - before[1]
            if server.poll() is not None:
                raise RuntimeError(f"planner_server exited with {server.returncode}")
    finally:
        stop_process(server)
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _stat(values: list[float], scale: float = 1.0, digits: int = 3) -> str:
    if not values:
        return "-"
    v = np.asarray(values) * scale
    return f"{v.mean():.{digits}f} [{v.min():.{digits}f}, {v.max():.{digits}f}]"


def _cpu_split(data: dict[str, object]) -> str:
    """CPU ms per request of a client run: the client process over its timed requests, the
    server process and its workers over the whole run (its 2 warm-up requests included)."""
    n = len(data["rows"])
    if not n or "cpu" not in data:
        return "-"
    parts = [1e3 * float(data["cpu"]) / n]
    parts += [1e3 * float(data.get(k, math.nan)) / (n + 2) for k in ("server_cpu", "workers_cpu")]
    return " / ".join("-" if math.isnan(v) else f"{v:.1f}" for v in parts)


def format_report(
    n_goals: int,
    requests: int,
    service: dict[int, dict[str, object]],
    pipe: dict[str, object],
    rrt: dict[str, object],
    workers: int,
) -> str:
    """Markdown: service latency table, then planners side by side on the same goals."""
    lines = [
        f"{requests} requests per row over {n_goals} goals sampled from the default scene's "
        "target region, from its start configuration; round trip = `call_async` to response "
        "in a separate client process (each client an rclpy client in its own thread, on one "
        "node; CPU from the OS's "
        "per-process accounting). planner_server "
        f"plans in {workers} worker processes on a machine with {os.cpu_count()} cores "
        f"({default_workers()} usable by this process), which the server, the client "
        "process and the machine's other work share.",
        "",
        "| Clients | p50 (ms) | p95 (ms) | p99 (ms) | dropped | errors | throughput (req/s) "
        "| server planning p50 (ms) | CPU per request: clients / server / workers (ms) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    one = service.get(1)
    base = percentiles([r["latency"] for r in one["rows"] if not r["dropped"]])[0] if one else 0
    ratios = []
    for c, data in service.items():
        rows = data["rows"]
        answered = [r for r in rows if not r["dropped"]]
        dropped = len(rows) - len(answered) + (requests - len(rows))
        errors = sum(r["error_code"] != 1 for r in answered)
        p50, p95, p99 = percentiles([r["latency"] for r in answered])
        plan50 = percentiles([r["planning_time"] for r in answered])[0]
        if c != 1 and base > 0:
            ratios.append(
                f"{c} clients: p50 {p50 / base:.1f}x and p99 {p99 / base:.1f}x the 1-client p50"
            )
        lines.append(
            f"| {c} | {p50:.1f} | {p95:.1f} | {p99:.1f} | {dropped} | {errors} "
            f"| {len(answered) / data['wall']:.1f} | {plan50:.1f} | {_cpu_split(data)} |"
        )
    if ratios:
        lines += ["", "; ".join(ratios) + "."]
    p50, p95, p99 = percentiles(pipe["times"])
    r50, r95, r99 = percentiles(rrt["times"])
    ratio = r50 / p50 if p50 > 0 else float("nan")
    lines += [
        "",
        "Same goals, in process (planning time = the whole request: validation, rollout, "
        "verification, TOPP-RA timing, exact check; RRTConnect's = IK + search + "
        "simplification, untimed). TCP length and exact clearance over successes.",
        "",
        "| Planner | success | fallback used | p50 (ms) | p95 (ms) | p99 (ms) | TCP length (m) "
        "| exact clearance (cm) |",
        "|---|---|---|---|---|---|---|---|",
        f"| pipeline ({pipe['policy']}) | {pipe['success']}/{n_goals} | {pipe['fallback']} "
        f"| {p50:.1f} | {p95:.1f} | {p99:.1f} | {_stat(pipe['tcp'])} "
        f"| {_stat(pipe['clearance'], 100, 2)} |",
        f"| IK + RRTConnect | {rrt['success']}/{n_goals} | - | {r50:.1f} | {r95:.1f} "
        f"| {r99:.1f} | {_stat(rrt['tcp'])} | {_stat(rrt['clearance'], 100, 2)} |",
        "",
        f"Median speed-up of the pipeline over IK + RRTConnect: {ratio:.1f}x.",
    ]
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench service``."""
    parser = sub.add_parser("service", help="planner service round trips vs RRTConnect")
    parser.add_argument("--scene", default="default")
    parser.add_argument("--policy", default="", help="file or folder (default models/policies)")
    parser.add_argument("--goals", type=int, default=50, help="distinct goals, reused in order")
    parser.add_argument("--requests", type=int, default=200)
    parser.add_argument("--clients", default="1,8", help="comma-separated client counts")
    parser.add_argument(
        "--workers", type=int, default=0, help="planner worker processes (0 = one per core)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="Markdown file to write the report into")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the three parts, print the report and optionally write it."""
    try:
        clients = [int(c) for c in args.clients.split(",")]
    except ValueError:
        raise UserError(f"--clients: comma-separated integers, not {args.clients!r}") from None
    if not clients or min(clients) < 1:
        raise UserError(f"--clients: every count must be >= 1, got {args.clients!r}")
    if args.workers < 0:
        raise UserError(f"--workers must be >= 0 (0 = one per core), got {args.workers}")
    workers = args.workers or default_workers()
    scene = load_scene(args.scene)
    policy = args.policy or str(models_dir() / "policies")
    goals = sample_goals(scene, args.goals, args.seed)
    t0 = time.perf_counter()
    pipe = run_in_process(scene, policy, goals)
    rrt = run_rrtconnect(scene, goals, args.seed)
    service = run_service(args.scene, policy, goals, scene, args.requests, clients, workers)
    report = format_report(len(goals), args.requests, service, pipe, rrt, workers)
    print(report)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.out:
        command = (
            f"urplanner bench service --scene {args.scene} --goals {args.goals} "
            f"--requests {args.requests} --clients {args.clients} --workers {workers} "
            f"--seed {args.seed}"
        )
        write_section(args.out, "bench service", command, report)
        print(f"wrote {args.out}")
    return 0
