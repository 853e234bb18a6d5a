"""SIGINT and SIGTERM stop a node at any moment of its life, within a bounded time.

Every node runs as a subprocess in its own session, so a test can neither hang (each wait
has a timeout and a stuck process is killed) nor leave processes behind (the session's
process group must be empty at the end). ``signal_probe.py`` puts a small node in each
phase that used to lose a signal (construction, a spin with nothing to wake it, a long
callback on the main thread or on a pool thread, a clean-up that never ends);
``planner_server`` is stopped at seeded random moments: while it starts, while it serves,
during a large scene update and during a plan.
"""

from __future__ import annotations

import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.shutdown", reason="urplanner_ros not built")

from ros_processes import find_executable, module_domain, ros_env  # noqa: E402

from urplanner_ros import shutdown  # noqa: E402

PROBE = Path(__file__).with_name("signal_probe.py")
#: The acceptance bound: from the signal to the exit.
EXIT_BOUND_S = 10.0
#: Bounds a wait for a phase that should come much sooner (a busy machine is slow).
PHASE_WAIT_S = 120.0


class Child:
    """A subprocess in its own session whose output lines are collected by a thread."""

    def __init__(self, argv: list[str], env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            argv,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def _drain(self, timeout: float) -> bool:
        """Collect lines for up to ``timeout`` s; ``False`` once the output ended."""
        try:
            line = self._queue.get(timeout=timeout)
        except queue.Empty:
            return True
        if line is None:
            self._queue.put(None)
            return False
        self.lines.append(line)
        return True

    def drain_now(self) -> None:
        """Collect the lines already read."""
        while not self._queue.empty() and self._drain(0.0):
            pass

    def wait_line(self, text: str, timeout: float = PHASE_WAIT_S) -> bool:
        end = time.monotonic() + timeout
        while not any(text in line for line in self.lines):
            if time.monotonic() > end or not self._drain(0.05):
                return any(text in line for line in self.lines)
        return True

    def stop_within(self, sig: int, bound: float) -> tuple[int | None, float, bool]:
        """Send ``sig``: the exit status (``None``: still running after ``bound``), the
        seconds it took, and whether processes of its session outlived it by 5 s (worker
        processes it should have ended). Then the whole session is killed."""
        sent = time.monotonic()
        self.proc.send_signal(sig)
        try:
            status: int | None = self.proc.wait(bound)
        except subprocess.TimeoutExpired:
            status = None
        took = time.monotonic() - sent
        end = time.monotonic() + 5.0
        while self.group_left() and time.monotonic() < end:
            time.sleep(0.05)
        lingering = self.group_left()
        self.kill_group()
        while self._drain(0.2):
            pass
        return status, took, lingering

    def group_left(self) -> bool:
        """Whether any process of the child's session is still alive."""
        try:
            os.killpg(self.proc.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def kill_group(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            pass

    @property
    def log(self) -> str:
        return "\n".join(self.lines)


def _probe(mode: str, grace: float | None = None) -> Child:
    argv = [sys.executable, str(PROBE), mode] + ([] if grace is None else [str(grace)])
    return Child(argv, ros_env(module_domain(__name__)))


PHASES = {"construct": "constructing", "spin": "spinning", "callback": "in callback"}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("mode", ["construct", "spin", "callback", "worker"])
def test_a_signal_in_every_phase_ends_the_node_with_its_clean_up(mode, sig):
    child = _probe(mode)
    try:
        assert child.wait_line(PHASES.get(mode, "in callback")), child.log
        time.sleep(random.Random(f"{mode}{sig}").uniform(0.0, 0.3))
        status, took, lingering = child.stop_within(sig, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == 0, f"status {status} after {took:.1f} s:\n{child.log}"
    assert took < EXIT_BOUND_S
    # A node that was built is closed; one interrupted while being built has nothing to close.
    assert not lingering
    assert ("closed" in child.log) == (mode != "construct"), child.log
    if mode == "worker":  # the pool thread still sleeps: the exit does not wait for it
        assert "not waiting for the threads still running" in child.log, child.log


def test_a_swallowed_interrupt_is_delivered_again_until_the_clean_up_starts():
    child = _probe("swallow")
    try:
        assert child.wait_line("swallowing"), child.log
        status, took, lingering = child.stop_within(signal.SIGTERM, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == 0, f"status {status} after {took:.1f} s:\n{child.log}"
    # The first KeyboardInterrupt was lost in construction; the next one ended the spin.
    assert "swallowed" in child.log and "spinning" in child.log and "closed" in child.log
    assert not lingering


def _frame_in(path: str):
    """A live frame whose code comes from file ``path``."""
    scope: dict[str, object] = {}
    exec(compile("import sys\nframe = sys._getframe()", path, "exec"), scope)
    return scope["frame"]


def test_no_interrupt_is_raised_inside_llvmlite_s_binding_until_the_main_thread_leaves():
    native = _frame_in(os.path.join(os.sep, "venv", "llvmlite", "binding", "ffi.py"))
    ours = _frame_in(os.path.join(os.sep, "src", "urplanner_ros", "node.py"))
    # Numba's compiler is plain Python: a cold compile must stay interruptible.
    compiler = _frame_in(os.path.join(os.sep, "venv", "numba", "core", "compiler.py"))
    assert shutdown.in_native_code(native) and not shutdown.in_native_code(ours)
    assert not shutdown.in_native_code(compiler)
    assert not shutdown.in_native_code(None)
    interrupts = shutdown.Interrupts(grace=None)
    # In llvmlite's binding (a ctypes callback, a finalizer): noted, retried soon.
    interrupts._handler(signal.SIGINT, native)
    assert interrupts.received == "SIGINT" and interrupts._deferred
    # Out of it: the interrupt is raised, once.
    with pytest.raises(KeyboardInterrupt, match="SIGINT"):
        interrupts._handler(signal.SIGINT, ours)
    assert not interrupts._deferred
    interrupts._handler(signal.SIGINT, ours)  # the clean-up runs: nothing raised


def test_a_clean_up_that_never_ends_is_cut_off_with_every_thread_s_stack():
    child = _probe("hang", grace=1.0)
    try:
        assert child.wait_line("spinning"), child.log
        status, took, lingering = child.stop_within(signal.SIGTERM, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == shutdown.FORCED_EXIT_STATUS, child.log
    assert "not stopped 1 s after SIGTERM" in child.log
    assert "in close" in child.log  # the stuck thread's frame, from faulthandler
    assert not lingering


def test_a_clean_up_stuck_holding_the_gil_is_cut_off_by_faulthandler_s_watchdog():
    child = _probe("gil", grace=1.0)
    try:
        assert child.wait_line("spinning"), child.log
        status, took, lingering = child.stop_within(signal.SIGTERM, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == shutdown.FORCED_EXIT_STATUS, f"status {status}, {took:.1f} s:\n{child.log}"
    # The deadline's thread never got the GIL; the watchdog dumped the stacks and exited.
    assert "closed" in child.log and "not stopped" not in child.log, child.log
    assert "Timeout (0:00:03)!" in child.log and "in close" in child.log, child.log
    assert not lingering


def test_a_node_stopped_by_a_signal_runs_atexit_and_skips_the_interpreter_s_teardown():
    child = _probe("teardown")
    try:
        assert child.wait_line("spinning"), child.log
        status, took, lingering = child.stop_within(signal.SIGINT, EXIT_BOUND_S)
    finally:
        child.kill_group()
    # A teardown that blocks would have held it until faulthandler's watchdog (status 1).
    assert status == 0, f"status {status} after {took:.1f} s:\n{child.log}"
    assert "closed" in child.log and "at exit" in child.log, child.log
    assert "Timeout" not in child.log, child.log
    assert not lingering


def _start(module: str) -> Child:
    """A console script's way in (:func:`urplanner_ros.start.run`) to ``module``."""
    code = (
        f"import sys; sys.path.insert(0, {str(PROBE.parent)!r}); "
        f"from urplanner_ros import start; start.run({module!r})"
    )
    return Child([sys.executable, "-c", code], ros_env(module_domain(__name__)))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_the_node_s_modules_load_ends_it_at_once_without_a_traceback(sig):
    child = _start("slow_import_probe")
    try:
        assert child.wait_line("importing"), child.log
        status, took, lingering = child.stop_within(sig, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == -int(sig), f"status {status} after {took:.1f} s:\n{child.log}"
    assert f"{signal.Signals(sig).name} while starting: stopped" in child.log
    assert "Traceback" not in child.log and "ImportError" not in child.log, child.log
    assert not lingering


def test_the_premise_a_sigint_in_a_compiled_module_s_initialization_is_an_import_error():
    code = f"import sys; sys.path.insert(0, {str(PROBE.parent)!r}); import slow_import_probe"
    child = Child([sys.executable, "-c", code], ros_env(module_domain(__name__)))
    try:
        assert child.wait_line("importing"), child.log
        status, _, _ = child.stop_within(signal.SIGINT, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == 1 and "ImportError: initialization failed" in child.log, child.log


def test_a_node_s_main_runs_with_the_handlers_that_were_in_place(tmp_path, monkeypatch):
    from urplanner_ros import start

    (tmp_path / "handlers_probe.py").write_text(
        "import signal\nseen = []\n"
        "def main():\n"
        "    seen.extend(signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM))\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    before = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]
    start.run("handlers_probe")
    import handlers_probe

    assert handlers_probe.seen == before
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == before


def test_every_console_script_starts_through_the_early_handlers():
    import importlib.metadata

    from urplanner_ros import start

    scripts = [
        e for e in importlib.metadata.entry_points(group="console_scripts")
        if e.value.startswith("urplanner_ros.")
    ]  # fmt: skip
    assert len(scripts) >= 12
    for script in scripts:
        assert script.value == f"urplanner_ros.start:{script.name}", script
        target = getattr(start, script.name)
        assert target.func is start.run and importlib.util.find_spec(target.args[0]), script


def test_a_second_signal_does_not_interrupt_the_clean_up():
    child = _probe("hang", grace=2.0)
    try:
        assert child.wait_line("spinning"), child.log
        child.proc.send_signal(signal.SIGINT)
        assert child.wait_line("closed", 30.0), child.log
        status, _, lingering = child.stop_within(signal.SIGINT, EXIT_BOUND_S)
    finally:
        child.kill_group()
    assert status == shutdown.FORCED_EXIT_STATUS, child.log
    assert "KeyboardInterrupt" not in child.log, child.log


# -- planner_server at random moments --------------------------------------------------------

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: (moment, signal, delay): 8 stops while it starts (``delay`` s after the spawn: imports,
#: construction, warm-up, worker start), 4 each while serving, during an update of 10,000
#: boxes and during a plan (``delay`` s after the call): 20 in all, seeded, so a failure
#: reproduces.
_rng = random.Random(2326)
TRIALS = [("starting", _SIGNALS[k % 2], _rng.uniform(0.2, 6.0)) for k in range(8)] + [
    (moment, _SIGNALS[k % 2], _rng.uniform(0.0, 1.0))
    for moment in ("serving", "update", "plan")
    for k in range(4)
]


@pytest.fixture(scope="module")
def client():
    """A node of the test's own in a context of its own, with the two service clients."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from urplanner_msgs_py.srv import PlanToPose, UpdateScene

    domain = module_domain(__name__)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("stop_trial_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    plan = node.create_client(PlanToPose, "/stop_trial/urplanner/plan")
    update = node.create_client(UpdateScene, "/stop_trial/urplanner/update_scene")
    try:
        yield domain, executor, plan, update
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


def _ten_thousand_boxes():
    from urplanner_msgs_py.msg import ObstacleUpdate
    from urplanner_msgs_py.srv import UpdateScene

    request = UpdateScene.Request()
    for k in range(10_000):
        msg = ObstacleUpdate(id=f"b{k}", operation=ObstacleUpdate.ADD)
        msg.primitive.type = msg.primitive.BOX
        msg.primitive.dimensions = [0.01, 0.01, 0.01]
        msg.pose.position.x = 2.0 + 0.02 * (k % 100)
        msg.pose.position.y = 2.0 + 0.02 * (k // 100)
        msg.pose.position.z = 0.5
        msg.pose.orientation.w = 1.0
        request.updates.append(msg)
    return request


def _plan_request():
    from urplanner_core.execution.goals import region_goals
    from urplanner_core.scene.scene import load_scene
    from urplanner_msgs_py.srv import PlanToPose
    from urplanner_ros.conversions import matrix_to_pose

    scene = load_scene("default")
    request = PlanToPose.Request()
    request.goal.header.frame_id = scene.robot.base_frame
    request.goal.pose = matrix_to_pose(region_goals(scene, 1, 7)[0])
    return request


@pytest.mark.slow
@pytest.mark.parametrize(
    ("moment", "sig", "delay"),
    TRIALS,
    ids=[f"{m}-{signal.Signals(s).name}-{d:.2f}s" for m, s, d in TRIALS],
)
def test_planner_server_stops_within_the_bound_at_any_moment(client, moment, sig, delay):
    domain, executor, plan, update = client
    child = Child(
        [
            str(find_executable("planner_server")),
            "--ros-args",
            "-r",
            "__ns:=/stop_trial",
            "-p",
            "workers:=1",
            "-p",
            "max_obstacles:=20000",
        ],  # fmt: skip
        {**ros_env(domain), shutdown.TRACE_ENV: "1"},
    )
    try:
        if moment == "starting":
            time.sleep(delay)
        else:
            assert child.wait_line("serving scene"), child.log
            assert plan.wait_for_service(timeout_sec=PHASE_WAIT_S), child.log
            if moment == "update":
                update.call_async(_ten_thousand_boxes())
            elif moment == "plan":
                plan.call_async(_plan_request())
            end = time.monotonic() + delay
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.01)
        child.drain_now()
        handled = "handled from here on" in child.log
        status, took, lingering = child.stop_within(sig, EXIT_BOUND_S)
    finally:
        child.kill_group()
    # Before the node's main() runs (Python still importing) the default action applies.
    allowed = {0} if handled else {0, -int(sig)}
    assert status in allowed, f"status {status} after {took:.1f} s:\n{child.log}"
    assert took < EXIT_BOUND_S
    assert not lingering, f"processes of the server's session left behind:\n{child.log}"
