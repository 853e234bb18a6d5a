"""``urplanner bench replanner``: the rate the replanner sustains while tracking a basket.

Per configured rate: ``fake_arm`` (100 Hz joint states), ``replanner`` at ``rate_hz`` and
``basket`` (the moving goal) run as subprocesses of the sourced workspace's Python, each
with this process's ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; a
probe (:mod:`urplanner_ros.bench.rate_probe`) records when each command and each new plan
arrives for ``--seconds`` once both flow. Reported: the achieved command rate, its worst 1 s
window, the inter-arrival gaps (p99, max) and the re-plans per second. The replanner
plans in a worker process, so the rate loop is not starved by planning. Like
:mod:`urplanner_ros.bench.service`, this module imports no ROS.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_ros.bench.service import ros_env, stop_process

COMMAND_TOPIC = "/joint_trajectory_controller/joint_trajectory"
PLAN_TOPIC = "/replanner/planned_trajectory"


def rate_stats(times: list[float], window: float = 1.0) -> dict[str, float]:
    """Mean rate, worst ``window``-second rate and inter-arrival gaps of receive times (s)."""
    t = np.sort(np.asarray(times, dtype=float))
    if len(t) < 2:
        return {"messages": float(len(t)), "rate": 0.0, "worst": 0.0, "p99_gap": np.nan,
                "max_gap": np.nan}  # fmt: skip
    gaps = np.diff(t)
    span = t[-1] - t[0]
    starts = t[t <= t[-1] - window]
    counts = [np.count_nonzero((t >= s) & (t < s + window)) for s in starts]
    return {
        "messages": float(len(t)),
        "rate": (len(t) - 1) / span,
        "worst": float(min(counts)) / window if counts else (len(t) - 1) / span,
        "p99_gap": float(np.percentile(gaps, 99)),
        "max_gap": float(gaps.max()),
    }


def run_rate(scene: str, rate_hz: float, seconds: float) -> dict[str, object]:
    """One configured rate: start the nodes, probe, stop; the probe's receive times."""
    env = ros_env()
    tmp = Path(tempfile.mkdtemp(prefix="urplanner_bench_replanner_"))
    logs = []

    def start(module: str, *ros_args: str) -> subprocess.Popen:
        log = (tmp / f"{module}.log").open("w")
        logs.append(log)
        cmd = [sys.executable, "-m", f"urplanner_ros.{module}", "--ros-args", *ros_args]
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)

    procs = [
        start("fake_arm", "-p", f"scene:={scene}"),
        start("replanner", "-p", f"scene:={scene}", "-p", f"rate_hz:={rate_hz}"),
        start("basket", "-p", f"scene:={scene}", "-p", "min_subscribers:=1"),
    ]
    out = tmp / "probe.json"
    try:
        probe = [sys.executable, "-m", "urplanner_ros.bench.rate_probe", str(out)]
        probe += ["--topic", COMMAND_TOPIC, "--topic", PLAN_TOPIC, "--seconds", str(seconds)]
        subprocess.run(probe, env=env, check=True, timeout=seconds + 120)
        for proc, name in zip(procs, ("fake_arm", "replanner", "basket"), strict=True):
            if proc.poll() is not None:
                raise RuntimeError(f"{name} exited with {proc.returncode}: see {tmp}/{name}.log")
    finally:
        for proc in reversed(procs):
            stop_process(proc)
        for log in logs:
            log.close()
    data = json.loads(out.read_text())
    if not data["started"]:
        raise RuntimeError(f"no commands or plans within the probe's wait: see {tmp}")
    return data["topics"]


def format_report(results: dict[float, dict[str, list[float]]], seconds: float) -> str:
    """Markdown table: one row per configured rate."""
    lines = [
        f"Basket tracking on the default scene, {seconds:g} s per row after commands and "
        "plans flow; receive times in a separate probe process.",
        "",
        "| rate_hz | commands | achieved (Hz) | worst 1 s (Hz) | p99 gap (ms) | max gap (ms) "
        "| re-plans (1/s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for rate_hz, topics in results.items():
        c = rate_stats(topics[COMMAND_TOPIC])
        plans = len(topics[PLAN_TOPIC]) / seconds
        lines.append(
            f"| {rate_hz:g} | {c['messages']:.0f} | {c['rate']:.1f} | {c['worst']:.0f} "
            f"| {1e3 * c['p99_gap']:.1f} | {1e3 * c['max_gap']:.1f} | {plans:.1f} |"
        )
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench replanner``."""
    parser = sub.add_parser("replanner", help="replanner command rate while tracking a basket")
    parser.add_argument("--scene", default="default")
    parser.add_argument("--rates", default="50,100", help="comma-separated rate_hz values")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--out", type=Path, help="Markdown file to write the report into")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run every rate, print the report and optionally write it."""
    rates = [float(r) for r in args.rates.split(",")]
    results = {rate: run_rate(args.scene, rate, args.seconds) for rate in rates}
    report = format_report(results, args.seconds)
    print(report)
    if args.out:
        command = (
            f"urplanner bench replanner --scene {args.scene} --rates {args.rates} "
            f"--seconds {args.seconds:g}"
        )
        write_section(args.out, "bench replanner", command, report)
        print(f"wrote {args.out}")
    return 0
