"""``urplanner_demo``: the whole ROS demo as subprocesses, then the bag analysis.

1. ``recorder`` (every demo topic → a rosbag2 MCAP bag, ``/robot_description``,
   ``/diagnostics`` and the action's feedback included), ``description_publisher`` (the
   robot on the latched ``/robot_description``), ``planner_server`` and ``fake_arm`` start;
2. ``task_executive`` sends ``--goals`` goals from the scene's target region to the
   ``/urplanner/move_to_pose`` action, which plans, executes and monitors each;
3. ``basket`` moves a goal around the region and ``replanner`` tracks it for
   ``--basket-seconds``;
4. everything stops cleanly: SIGINT, then SIGTERM after a timeout, SIGKILL as the last
   resort, newest process first, the recorder last; no process outlives the demo;
5. ``urplanner bag analyze`` runs on the bag: the table and the plot paths are printed;
6. the pick-and-place phase (``--pick-task``, default ``models/tasks/bookshelf_pick.yaml``;
   empty: skipped): ``recorder``, ``planner_server`` and ``fake_arm`` start again in the
   task's scene and ``pick_place`` runs the cycle (pre-grasp, approach, attach, retreat,
   carry, place, detach, depart, home), each segment planned, exact-checked and executed;
   its bag's analysis lists the cycle per segment.

Every child gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and one ``ROS_DOMAIN_ID``
(``--domain-id``, else the inherited one, else one derived from the PID). Executables are
found like ``ros2 run`` finds them: ``<prefix>/lib/urplanner_ros/<name>`` on
``AMENT_PREFIX_PATH``. Node output goes to ``OUT/logs/<name>.log``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

PACKAGE = "urplanner_ros"
#: The shipped pick-and-place task (a name in ``models/tasks``, or a task file's path).
DEFAULT_PICK_TASK = "bookshelf_pick"
PLANNED = "/urplanner/planned_trajectory"
#: Topics the demo records.
TOPICS = (
    "/joint_states",
    "/joint_trajectory_controller/joint_trajectory",
    PLANNED,
    "/urplanner/markers",
    "/urplanner/goal",
    "/task_executive/goal",
    "/replanner/planned_trajectory",
    "/replanner/status",
    "/urplanner/move_to_pose/_action/feedback",
    "/urplanner/move_to_pose/_action/status",
    "/robot_description",
    "/diagnostics",
)


def run_bag_path(root: str = "out/bags") -> str:
    """A bag directory of its own for one run (the recorder refuses an existing one)."""
    return f"{root}/urplanner_demo_{datetime.now():%Y%m%d-%H%M%S_%f}"


def find_executable(name: str) -> Path:
    """``<prefix>/lib/urplanner_ros/<name>`` of the first prefix on AMENT_PREFIX_PATH."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        path = Path(prefix) / "lib" / PACKAGE / name
        if prefix and path.is_file() and os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(
        f"executable {name} of {PACKAGE} not found on AMENT_PREFIX_PATH: build the workspace "
        "and source ros2_ws/install/setup.bash"
    )


def ros_args(params: dict[str, object]) -> list[str]:
    """``--ros-args -p name:=value ...`` for scalar and list parameters."""
    out = ["--ros-args"]
    for name, value in params.items():
        if isinstance(value, list | tuple):
            value = "[" + ",".join(f"'{v}'" if isinstance(v, str) else str(v) for v in value) + "]"
        elif isinstance(value, bool):
            value = str(value).lower()
        out += ["-p", f"{name}:={value}"]
    return out


@dataclass
class Processes:
    """The demo's child processes, started with one ROS environment and stopped in order."""

    env: dict[str, str]
    logs: Path
    children: list[tuple[str, subprocess.Popen]] = field(default_factory=list)

    def start(self, name: str, args: list[str], console: bool = False) -> subprocess.Popen:
        """Start executable ``name``; output to its log file (and the console if asked)."""
        self.logs.mkdir(parents=True, exist_ok=True)
        log = (self.logs / f"{name}.log").open("w")
        proc = subprocess.Popen(
            [str(find_executable(name)), *args],
            env=self.env,
            stdout=None if console else log,
            stderr=subprocess.STDOUT if not console else None,
            start_new_session=True,  # our signals only: a terminal Ctrl-C reaches the demo
        )
        self.children.append((name, proc))
        return proc

    def wait_for_log(self, name: str, texts: tuple[str, ...], timeout: float) -> bool:
        """Wait until every one of ``texts`` appears in the log of ``name`` (or it exits)."""
        path = self.logs / f"{name}.log"
        proc = dict(self.children)[name]
        end = time.monotonic() + timeout
        while time.monotonic() < end and proc.poll() is None:
            text = path.read_text() if path.exists() else ""
            if all(t in text for t in texts):
                return True
            time.sleep(0.1)
        return False

    def stop(self, name: str, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL the named child; returns its exit status."""
        for i, (child, proc) in enumerate(self.children):
            if child == name:
                del self.children[i]
                return _stop(proc, sigint_timeout, sigterm_timeout)
        raise KeyError(name)

    def finish(self, name: str, timeout: float) -> int:
        """Wait up to ``timeout`` s for the named child to exit by itself, then stop it;
        its exit status (1 when it had to be stopped)."""
        proc = dict(self.children)[name]
        try:
            code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            print(f"urplanner_demo: {name} timed out", file=sys.stderr)
            code = 1
        self.stop(name)
        return code

    def stop_all(self) -> None:
        """Stop every child, newest first."""
        while self.children:
            self.stop(self.children[-1][0])


def _stop(proc: subprocess.Popen, sigint_timeout: float, sigterm_timeout: float) -> int:
    for sig, timeout in ((signal.SIGINT, sigint_timeout), (signal.SIGTERM, sigterm_timeout)):
        if proc.poll() is not None:
            return proc.returncode
        proc.send_signal(sig)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            continue
    proc.kill()
    return proc.wait()


def demo_env(domain_id: int | None) -> dict[str, str]:
    """This process's environment with the demo's ROS discovery settings."""
    env = dict(os.environ)
    if domain_id is None:
        domain_id = int(env.get("ROS_DOMAIN_ID") or (os.getpid() % 90 + 10))
    if not 0 <= domain_id <= 101:
        raise ValueError(f"ROS_DOMAIN_ID {domain_id} is outside 0-101")
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


#: A replanner plan while tracking the basket should be shorter than this (s of motion).
REPLAN_MOTION_LIMIT = 2.0


def demo_counts(executive_results: Path, analysis: object) -> list[str]:
    """Two summary lines: the task executive's goals answered by the fallback, and the
    replanner's plans longer than :data:`REPLAN_MOTION_LIMIT` of motion."""
    lines = []
    try:
        rows = [json.loads(x) for x in executive_results.read_text().splitlines() if x]
    except (OSError, json.JSONDecodeError) as exc:
        lines.append(f"task executive: no results ({exc})")
    else:
        fallback = sum(bool(r.get("fallback")) for r in rows)
        failed = sum(r.get("code") != "SUCCESS" for r in rows)
        lines.append(
            f"task executive: {len(rows)} goals, {fallback} answered by the fallback, "
            f"{failed} not planned"
        )
    plans = [t for t in analysis.trajectories if "replanner" in t.topic]
    if plans:
        longest = max(t.duration for t in plans)
        long = sum(t.duration >= REPLAN_MOTION_LIMIT for t in plans)
        lines.append(
            f"replanner: {len(plans)} plans, {long} with {REPLAN_MOTION_LIMIT:g} s of motion or "
            f"more (longest {longest:.2f} s)"
        )
    else:
        lines.append("replanner: no plans recorded")
    return lines


def run_demo(args: argparse.Namespace) -> int:
    """Run the phases (module docstring); returns the process exit status."""
    from urplanner_core.bags.analyze import analyze_bag, format_table, write_outputs
    from urplanner_core.scene.scene import load_scene

    t0 = time.monotonic()
    out = args.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    bag = out / "bag"
    env = demo_env(args.domain_id)
    procs = Processes(env, out / "logs")
    print(f"urplanner_demo: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, output in {out}")

    def stop_on_sigterm(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop_on_sigterm)
    status = 0
    try:
        procs.start("recorder", ros_args({"topics": list(TOPICS), "output": str(bag)}))
        # The robot for every node, as robot_state_publisher offers it (latched).
        procs.start("description_publisher", ros_args({"scene": args.scene}))
        procs.start("planner_server", ros_args({"scene": args.scene}))
        procs.start("fake_arm", ros_args({"scene": args.scene}))
        # Idle without a goal; started now so that its start-up overlaps the first phase.
        procs.start("replanner", ros_args({"scene": args.scene, "rate_hz": args.replan_rate}))
        recording = tuple(f"recording {t} " for t in ("/joint_states", PLANNED))
        if not procs.wait_for_log("recorder", recording, args.startup_timeout):
            raise RuntimeError(f"planner_server / fake_arm / recorder not up: see {procs.logs}")
        print(f"[{time.monotonic() - t0:5.1f} s] planner_server, fake_arm and recorder up")
        procs.start(
            "task_executive",
            ros_args(
                {
                    "scene": args.scene,
                    "goal_count": args.goals,
                    "seed": args.seed,
                    "goal_subscribers": 1,  # the recorder
                    "results_path": str(out / "executive.jsonl"),
                }
            ),
            console=True,
        )
        code = procs.finish("task_executive", args.executive_timeout)
        status = max(status, int(code != 0))
        print(f"[{time.monotonic() - t0:5.1f} s] task executive done (exit {code})")

        if args.basket_seconds > 0:
            if not procs.wait_for_log("replanner", ("replanner: ",), args.startup_timeout):
                raise RuntimeError(f"replanner not up: see {procs.logs}/replanner.log")
            # The replanner and the recorder subscribe to the goal: wait for both.
            basket = {"scene": args.scene, "start_delay": 0.2, "min_subscribers": 2}
            procs.start("basket", ros_args(basket))
            if not procs.wait_for_log("basket", ("basket on ",), args.startup_timeout):
                raise RuntimeError(f"basket not up: see {procs.logs}/basket.log")
            print(
                f"[{time.monotonic() - t0:5.1f} s] basket moving, replanner tracking for "
                f"{args.basket_seconds:g} s"
            )
            time.sleep(args.basket_seconds)
            procs.stop("basket")
        procs.stop("replanner")
        procs.stop("fake_arm")
        procs.stop("planner_server")
        procs.stop("description_publisher")
        recorder_code = procs.stop("recorder")
        print(
            f"[{time.monotonic() - t0:5.1f} s] all nodes stopped (recorder exit "
            f"{recorder_code}); analysing {bag}"
        )
    except BaseException:
        procs.stop_all()
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)

    scene = load_scene(args.scene)
    analysis = analyze_bag(bag, scene)
    print(format_table(analysis))
    for name, path in write_outputs(scene, analysis, bag, out / "analysis").items():
        print(f"{name}: {path}")
    for line in demo_counts(out / "executive.jsonl", analysis):
        print(line)
    if args.pick_task:
        status = max(status, run_pick_phase(args, env, out / "pick", t0))
    print(f"urplanner_demo: finished in {time.monotonic() - t0:.1f} s")
    return status


#: Topics the pick-and-place phase records.
PICK_TOPICS = (
    "/joint_states",
    PLANNED,
    "/pick_place/pick_cycle",
    "/urplanner/move_to_pose/_action/feedback",
)


def run_pick_phase(args: argparse.Namespace, env: dict[str, str], out: Path, t0: float) -> int:
    """The pick-and-place phase (module docstring, step 6); returns its exit status."""
    from urplanner_core.bags.analyze import analyze_bag, format_table
    from urplanner_core.execution.pick_cycle import load_pick_task
    from urplanner_core.robot.model import models_dir
    from urplanner_core.scene.scene import load_scene

    task_path = Path(args.pick_task)
    if not task_path.suffix:
        task_path = models_dir() / "tasks" / f"{args.pick_task}.yaml"
    task = load_pick_task(task_path)
    scene_ref = task.scene
    if not scene_ref.endswith((".yaml", ".yml")):
        scene_ref = str(models_dir() / "scenes" / f"{task.scene}.yaml")
    bag = out / "bag"
    procs = Processes(env, out / "logs")
    try:
        procs.start("recorder", ros_args({"topics": list(PICK_TOPICS), "output": str(bag)}))
        procs.start("planner_server", ros_args({"scene": scene_ref}))
        procs.start("fake_arm", ros_args({"scene": scene_ref}))
        recording = tuple(f"recording {t} " for t in ("/joint_states", PLANNED))
        if not procs.wait_for_log("recorder", recording, args.startup_timeout):
            raise RuntimeError(f"pick phase: nodes not up: see {procs.logs}")
        print(f"[{time.monotonic() - t0:5.1f} s] pick phase: planner_server on {task.scene} up")
        procs.start(
            "pick_place",
            ros_args(
                {
                    "task": str(task_path.resolve()),
                    "row_subscribers": 1,  # the recorder
                    "results_path": str(out / "pick.jsonl"),
                }
            ),
            console=True,
        )
        code = procs.finish("pick_place", args.executive_timeout)
        procs.stop("fake_arm")
        procs.stop("planner_server")
        procs.stop("recorder")
    except BaseException:
        procs.stop_all()
        raise
    analysis = analyze_bag(bag, load_scene(scene_ref))
    print(format_table(analysis))
    print(f"[{time.monotonic() - t0:5.1f} s] pick cycle done (exit {code}); bag {bag}")
    return int(code != 0)


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``urplanner_demo``."""
    parser = argparse.ArgumentParser(prog="urplanner_demo", description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="default", help="scene name or YAML path")
    parser.add_argument("--goals", type=int, default=10, help="task executive goals")
    parser.add_argument("--seed", type=int, default=0, help="seed of the goal draw")
    parser.add_argument("--basket-seconds", type=float, default=20.0, help="tracking phase (s)")
    parser.add_argument("--replan-rate", type=float, default=20.0, help="replanner rate (Hz)")
    parser.add_argument("--executive-timeout", type=float, default=120.0, help="(s)")
    parser.add_argument("--startup-timeout", type=float, default=60.0, help="(s)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: inherited)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument(
        "--pick-task",
        default=DEFAULT_PICK_TASK,
        help="pick-and-place task of the last phase: a name in models/tasks or a file ('' = "
        "skip it)",
    )
    return parser


def main(args: list[str] | None = None) -> None:
    """Entry point of ``urplanner_demo``."""
    try:
        sys.exit(run_demo(build_parser().parse_args(args)))
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
