"""Every node's main(): urplanner_ros.shutdown.run_node in-process, and the two mains with
an exit status of their own (task_executive, planner_server) as subprocesses.

The in-process tests start rclpy's default context (as a node's main does) and restore
the process's signal handlers afterwards.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.shutdown", reason="urplanner_ros not built")

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import uninstall_signal_handlers  # noqa: E402
from ros_processes import Executables, module_domain, wait_for  # noqa: E402

from urplanner_core.execution.goals import region_goals  # noqa: E402
from urplanner_core.geometry.boxes import Boxes  # noqa: E402
from urplanner_core.scene.scene import load_scene, save_scene, scene_with_obstacles  # noqa: E402
from urplanner_msgs_py.srv import PlanToPose  # noqa: E402
from urplanner_ros import shutdown  # noqa: E402
from urplanner_ros.conversions import matrix_to_pose  # noqa: E402

#: Seconds a test waits for what should take a fraction of that (bounds a hang only).
WAIT_S = 30.0


class Probe(Node):
    """Records its close() and destroy_node() calls with whether the context was valid."""

    def __init__(self, events: list[tuple[str, bool]], tick: object = None) -> None:
        super().__init__("node_main_probe")
        self.events = events
        if tick is not None:
            self.create_timer(0.02, tick)

    def close(self) -> None:
        self.events.append(("close", self.context.ok()))

    def destroy_node(self) -> None:
        self.events.append(("destroy", self.context.ok()))
        super().destroy_node()


class Stopped(Exception):
    pass


@pytest.fixture
def in_process(monkeypatch):
    """The test's own ROS domain; SIGINT/SIGTERM handlers and rclpy as they were after."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(module_domain(__name__)))
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    rclpy.try_shutdown()
    uninstall_signal_handlers()
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_the_run_gives_the_status_and_the_node_is_closed_then_destroyed(in_process):
    events: list[tuple[str, bool]] = []
    assert shutdown.run_node(lambda: Probe(events), [], run=lambda node: 3) == 3
    assert events == [("close", True), ("destroy", True)]
    assert not rclpy.ok()
    assert shutdown.run_node(lambda: Probe([]), [], run=lambda node: None) == 0


@pytest.mark.parametrize("error", [KeyboardInterrupt, ExternalShutdownException, Stopped])
def test_an_interrupt_ends_the_run_with_the_interrupted_status(in_process, error):
    events: list[tuple[str, bool]] = []

    def run(node: Node) -> int:
        raise error()

    status = shutdown.run_node(
        lambda: Probe(events), [], run=run, stop=(Stopped,), interrupted_status=5
    )
    assert status == 5
    assert [name for name, _ in events] == ["close", "destroy"]
    assert not rclpy.ok()


def test_an_executor_error_after_the_context_was_shut_down_is_an_interrupt(in_process):
    """rclpy's signal handler may shut the context down while the executor builds a wait
    set, which then raises RCLError (a RuntimeError): that ends the run as an interrupt."""
    events: list[tuple[str, bool]] = []

    def run(node: Node) -> int:
        rclpy.shutdown()
        raise RuntimeError("failed to initialize wait set: the given context is not valid")

    status = shutdown.run_node(lambda: Probe(events), [], run=run, interrupted_status=4)
    assert status == 4
    assert [name for name, _ in events] == ["close", "destroy"]
    assert not rclpy.ok()


def test_other_errors_propagate_after_the_clean_up(in_process):
    events: list[tuple[str, bool]] = []

    def run(node: Node) -> int:
        raise ValueError("broken")

    with pytest.raises(ValueError, match="broken"):
        shutdown.run_node(lambda: Probe(events), [], run=run, stop=(Stopped,))
    assert [name for name, _ in events] == ["close", "destroy"]
    assert not rclpy.ok()

    def broken_node() -> Node:
        raise RuntimeError("no node")

    with pytest.raises(RuntimeError, match="no node"):
        shutdown.run_node(broken_node, [])
    assert not rclpy.ok()


def test_a_node_whose_input_is_bad_exits_2_with_the_reason_and_no_traceback(
    in_process, capsys
):
    from urplanner_core.library.library import LibraryError

    def broken() -> Node:
        raise LibraryError("/tmp/lib: library.yaml is not YAML")

    assert shutdown.run_node(broken, []) == shutdown.START_ERROR_STATUS
    err = capsys.readouterr().err
    assert "cannot start: /tmp/lib: library.yaml is not YAML" in err
    assert "Traceback" not in err
    assert not rclpy.ok()


@pytest.mark.slow
def test_planner_server_with_a_broken_scene_file_exits_2_naming_it(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\x00\xff\x00 not yaml")
    exes = Executables(module_domain(__name__), tmp_path)
    proc = exes.start("planner_server", "--ros-args", "-p", f"scene:={bad}", "-p", "workers:=1")
    try:
        assert proc.wait(120) == shutdown.START_ERROR_STATUS, exes.log("planner_server")
    finally:
        exes.stop_all()
    log = exes.log("planner_server")
    assert "cannot start:" in log and str(bad) in log and "Traceback" not in log


def test_sigterm_ends_a_spinning_node_with_the_context_still_valid(in_process):
    """run_node's handlers: the signal raises KeyboardInterrupt in the spin, so the node is
    closed while the context is valid (rclpy's handler would have shut it down first), and
    the process's own handlers are back afterwards (test_stop_signals.py: every phase)."""
    before = signal.getsignal(signal.SIGTERM)
    events: list[tuple[str, bool]] = []
    sent = []

    def tick() -> None:
        if not sent:
            sent.append(time.monotonic())
            os.kill(os.getpid(), signal.SIGTERM)

    assert shutdown.run_node(lambda: Probe(events, tick), []) == 0
    assert sent and events == [("close", True), ("destroy", True)]
    assert not rclpy.ok()
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.slow
def test_task_executive_exits_1_when_the_action_does_not_appear(tmp_path):
    exes = Executables(module_domain(__name__), tmp_path)
    proc = exes.start(
        "task_executive", "--ros-args", "-p", "action:=/nobody/move_to_pose",
        "-p", "service_timeout:=0.5", "-p", "goal_count:=1",
    )  # fmt: skip
    try:
        assert proc.wait(120) == 1, exes.log("task_executive")
    finally:
        exes.stop_all()
    assert "action /nobody/move_to_pose did not appear" in exes.log("task_executive")


@pytest.mark.slow
def test_planner_server_serves_a_robot_description_and_stops_on_sigint(tmp_path):
    """main(): the robot from robot_description text (no temporary URDF left behind) plans;
    SIGINT ends it with status 0. The scene has no obstacles: the URDF's own segments
    (no spec) start at the base plate, inside the default scene's expanded table."""
    scene = scene_with_obstacles(load_scene("default"), Boxes.empty(), name="open")
    save_scene(scene, tmp_path / "open.yaml")
    temp = tmp_path / "tmp"
    temp.mkdir()
    params = tmp_path / "params.yaml"
    overrides = {"scene": str(tmp_path / "open.yaml"), "robot_description": scene.robot.urdf_xml}
    params.write_text(yaml.safe_dump({"urplanner": {"ros__parameters": overrides}}))
    domain = module_domain(__name__)
    exes = Executables(domain, tmp_path)
    exes.env["TMPDIR"] = str(temp)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("test_node_main_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    client = node.create_client(PlanToPose, "/urplanner/plan")
    try:
        proc = exes.start("planner_server", "--ros-args", "--params-file", str(params))
        end = time.monotonic() + 120.0
        while not client.wait_for_service(timeout_sec=0.5):
            assert proc.poll() is None, exes.log("planner_server")
            assert time.monotonic() < end, exes.log("planner_server")
        request = PlanToPose.Request()
        request.goal.header.frame_id = scene.robot.base_frame
        request.goal.pose = matrix_to_pose(region_goals(scene, 1, 0)[0])
        future = client.call_async(request)
        assert wait_for(future.done, 120.0, lambda: executor.spin_once(timeout_sec=0.05))
        response = future.result()
        assert response.error_code == PlanToPose.Response.SUCCESS, response.message
        proc.send_signal(signal.SIGINT)
        assert proc.wait(WAIT_S) == 0, exes.log("planner_server")
    finally:
        exes.stop_all()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    log = exes.log("planner_server")
    assert "serving scene 'open'" in log
    assert not list(temp.rglob("*.urdf")) and not list(temp.glob("robot_description*"))
