"""Every node's ``main()``: :func:`main` / :func:`run_node`, which stop on SIGINT or SIGTERM
at any moment of a node's life, with its clean-up, within a bounded time.

rclpy's own signal handler shuts the context down from its signal thread while the
executor may be between its "context ok?" check and building a wait set; the executor then
fails with ``RCLError`` instead of ExternalShutdownException, worker threads publish into a
dead context, a signal that arrives before ``rclpy.init`` or while the node is built is
lost or lands in the middle of the clean-up, and a node whose executor waits with nothing
to wake it (no timer) can miss the signal altogether. So rclpy starts without its handlers
and :class:`Interrupts` handles both signals:

- The first SIGINT or SIGTERM raises KeyboardInterrupt in the main thread, wherever it is
  (building the node, warming up, spinning, inside a callback the main thread runs), so
  :func:`run_node` cleans up with the context still valid. Later signals do not interrupt
  the clean-up.
- A thread woken by Python's signal wake-up fd makes sure the main thread notices at once:
  it triggers a guard condition of the node (an executor blocked in ``rcl_wait`` returns)
  and sends the main thread a no-op ``SIGURG`` (a blocking system call returns EINTR).
  So no node needs a timer to stop, and a signal during a long callback on another
  thread still ends the spin.
- A KeyboardInterrupt can be lost: raised inside a ctypes callback (numba's object cache
  notifies llvmlite through one while a kernel compiles or loads), Python prints
  "Exception ignored" and goes on. Until the clean-up starts, the signal is therefore
  delivered again every :data:`REDELIVER_S` s (the same signal, to the main thread), so
  one that was swallowed lands at the next.
- The handler never raises inside llvmlite's ctypes binding (a frame of
  :data:`NATIVE_PACKAGES` on the main thread's stack): an exception there interrupts its
  ctypes callbacks and finalizers half way, which left LLVM's heap corrupt (the process
  aborted, "corrupted size vs. prev_size"). The signal is then only noted, and delivered
  again every :data:`DEFERRED_RETRY_S` s until the main thread is out of that code. Numba's
  own compiler is pure Python and stays interruptible: a cold compile takes longer than the
  stop's bound.
- From the first signal on, a deadline runs: if the process has not ended
  ``grace`` s later (a clean-up stuck behind a long C call or a stuck thread), the stack of
  every thread goes to stderr and the process exits with :data:`FORCED_EXIT_STATUS`.
  That deadline is a Python thread, which cannot run while the main thread holds the GIL
  in a C call that never returns, nor once the interpreter tears itself down; so
  faulthandler's watchdog (a C thread that needs no GIL) backs it up :data:`BACKSTOP_S`
  later, dumping the stacks and exiting with the same status.
- A node's :func:`main` stopped by a signal runs the clean-up and the ``atexit``
  functions, then leaves with ``os._exit``: the interpreter's teardown (module globals'
  and C++ libraries' destructors) is skipped, a hang there being one no deadline can end.
"""

from __future__ import annotations

import atexit
import faulthandler
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import NoReturn, TypeVar

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from urplanner_core.errors import UserError

NodeT = TypeVar("NodeT", bound=Node)

#: Seconds from the first SIGINT/SIGTERM to a forced exit when the clean-up does not end
#: (``ros2 launch`` escalates to SIGTERM after 5 s and to SIGKILL 5 s later).
STOP_GRACE_S = 6.0
#: Exit status of a node that cannot start because of its input (as ``urplanner``'s CLI).
START_ERROR_STATUS = 2
#: Exit status of a forced exit (the clean-up did not end within the grace time); also
#: faulthandler's, whose watchdog is the backstop (module docs).
FORCED_EXIT_STATUS = 1
#: Seconds after the grace time at which faulthandler's watchdog ends the process.
BACKSTOP_S = 2.0
#: Seconds a node's ``main`` waits for callback threads still running after a signal.
EXIT_JOIN_S = 1.0
#: The signals that stop a node.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Set (to anything) to have :meth:`Interrupts.install` say when the handlers are in place.
TRACE_ENV = "URPLANNER_STOP_TRACE"
#: Seconds between deliveries of a stop signal that did not start the clean-up yet.
REDELIVER_S = 1.0
#: Seconds between deliveries while the main thread is in llvmlite's binding (module docs).
DEFERRED_RETRY_S = 0.1
#: Code the handler raises no KeyboardInterrupt in (path parts of their frames' files).
NATIVE_PACKAGES = (f"{os.sep}llvmlite{os.sep}binding{os.sep}",)
#: Frames of the interrupted stack :func:`in_native_code` looks at.
NATIVE_STACK_DEPTH = 64
#: Sent to the main thread to interrupt a blocking system call (ignored by default).
_WAKE_SIGNAL = signal.SIGURG


class Interrupts:
    """SIGINT/SIGTERM → KeyboardInterrupt in the main thread, noticed at once (module docs).

    Args:
        grace: seconds from the first signal to a forced exit (``None``: no deadline).
        status: the exit status of a forced exit.
    """

    def __init__(
        self, grace: float | None = STOP_GRACE_S, status: int = FORCED_EXIT_STATUS
    ) -> None:
        self.grace = grace
        self.status = status
        #: Name of the first signal received (``None``: none yet).
        self.received: str | None = None
        self._raised = False
        self._holding = False
        self._deferred = False
        self._signum = 0
        self._redeliver_thread: threading.Thread | None = None
        self._guard: object | None = None
        self._guard_lock = threading.Lock()
        self._deadline: threading.Timer | None = None
        self._backstop = False
        self._saved: dict[int, object] = {}
        self._old_fd = -1
        self._reader, self._writer = socket.socketpair()
        self._reader.setblocking(True)
        self._writer.setblocking(False)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="urplanner-signals", daemon=True)
        self._main = threading.main_thread().ident

    def install(self) -> Interrupts:
        """Install the handlers (main thread only) and start the watching thread."""
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("signal handlers can only be installed from the main thread")
        for sig in STOP_SIGNALS:
            self._saved[sig] = signal.signal(sig, self._handler)
        self._saved[_WAKE_SIGNAL] = signal.signal(_WAKE_SIGNAL, _ignore)
        self._old_fd = signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        self._thread.start()
        if os.environ.get(TRACE_ENV):
            sys.stderr.write("[urplanner] SIGINT/SIGTERM handled from here on\n")
            sys.stderr.flush()
        return self

    def uninstall(self) -> None:
        """Cancel the deadline, stop the thread, restore the previous handlers."""
        if self._deadline is not None:
            self._deadline.cancel()
        if self._backstop:
            faulthandler.cancel_dump_traceback_later()
        self._stopping.set()
        signal.set_wakeup_fd(self._old_fd)
        try:
            self._writer.send(b"\0")
        except OSError:
            pass
        self._thread.join(5.0)
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._reader.close()
        self._writer.close()

    def wake_with(self, guard: object | None) -> None:
        """Trigger ``guard`` (a guard condition of the running node) on a signal."""
        with self._guard_lock:
            self._guard = guard

    def hold(self) -> None:
        """From now on signals do not raise (the clean-up runs; the deadline still holds)."""
        self._raised = True
        self._holding = True

    def _arm_backstop(self) -> None:
        """Start faulthandler's watchdog, once (module docs). The signal handler does, as
        the main thread may go on to hold the GIL before the watching thread runs."""
        if self.grace is not None and not self._backstop:
            self._backstop = True
            faulthandler.dump_traceback_later(self.grace + BACKSTOP_S, exit=True)

    def _handler(self, signum: int, frame: object) -> None:
        self.received = self.received or signal.Signals(signum).name
        self._signum = self._signum or signum
        self._arm_backstop()
        if self._raised:
            return  # the clean-up runs: the deadline ends it if it hangs
        if in_native_code(frame):
            self._deferred = True  # delivered again shortly (module docs)
            return
        self._deferred = False
        self._raised = True
        raise KeyboardInterrupt(signal.Signals(signum).name)

    def _redeliver(self) -> None:
        """Deliver the stop signal again until the clean-up starts (module docs)."""
        while not self._stopping.wait(DEFERRED_RETRY_S if self._deferred else REDELIVER_S):
            if self._holding:
                return
            self._raised = False
            try:
                signal.pthread_kill(self._main, self._signum or signal.SIGINT)
            except (OSError, ProcessLookupError):
                return

    def _watch(self) -> None:
        while not self._stopping.is_set():
            try:
                data = self._reader.recv(64)
            except OSError:
                return
            if not data or self._stopping.is_set():
                return
            if not any(b in (int(s) for s in STOP_SIGNALS) for b in data):
                continue
            if self._deadline is None and self.grace is not None:
                self._deadline = threading.Timer(self.grace, self._expire)
                self._deadline.daemon = True
                self._deadline.start()
                self._arm_backstop()
            if self._redeliver_thread is None:
                self._redeliver_thread = threading.Thread(
                    target=self._redeliver, name="urplanner-redeliver", daemon=True
                )
                self._redeliver_thread.start()
            with self._guard_lock:
                guard = self._guard
            if guard is not None:
                try:
                    guard.trigger()
                except Exception:  # destroyed meanwhile: the node is being cleaned up
                    pass
            try:
                signal.pthread_kill(self._main, _WAKE_SIGNAL)
            except (OSError, ProcessLookupError):
                return

    def _expire(self) -> None:
        sys.stderr.write(
            f"[urplanner] not stopped {self.grace:g} s after {self.received}: exiting with "
            f"status {self.status}; the threads were at:\n"
        )
        sys.stderr.flush()
        faulthandler.dump_traceback(all_threads=True)
        os._exit(self.status)


def in_native_code(frame: FrameType | None) -> bool:
    """Whether the stack of ``frame`` (a signal handler's interrupted frame) runs code of
    :data:`NATIVE_PACKAGES` (within its innermost :data:`NATIVE_STACK_DEPTH` frames)."""
    for _ in range(NATIVE_STACK_DEPTH):
        if frame is None:
            return False
        if any(part in frame.f_code.co_filename for part in NATIVE_PACKAGES):
            return True
        frame = frame.f_back
    return False


def _ignore(signum: int, frame: object) -> None:
    """The wake-up signal's handler: nothing (it only interrupts a system call)."""


def run_node(
    make_node: Callable[[], NodeT],
    args: list[str] | None = None,
    *,
    run: Callable[[NodeT], int | None] = rclpy.spin,
    stop: tuple[type[BaseException], ...] = (),
    interrupted_status: int = 0,
    grace: float | None = STOP_GRACE_S,
    exiting: bool = False,
    interrupts: Interrupts | None = None,
) -> int:
    """A node's ``main()``: start rclpy, build the node, run it, clean up; the exit status.

    Args:
        make_node: builds the node (after rclpy is started).
        args: command-line arguments for ``rclpy.init`` (``None``: ``sys.argv``).
        run: runs the node until it is done, returning the exit status (``None``: 0);
            default ``rclpy.spin``, which returns only on a shutdown.
        stop: further exceptions that end a run as an interrupt does (e.g. a node's own
            "stopped between episodes").
        interrupted_status: the exit status when SIGINT/SIGTERM (KeyboardInterrupt), a
            shutdown of the context (ExternalShutdownException, or the RuntimeError an
            executor raises when the context was shut down under it) or one of ``stop``
            ended it.
        grace: seconds from the first signal to a forced exit (``None``: never).
        exiting: the caller exits the process right after (a node's ``main``): the
            handlers and the deadline stay in force through the interpreter's exit
            (threads it joins); ``False`` restores them on return (in-process use).
        interrupts: the signal handling to install (default: a new :class:`Interrupts`
            with ``grace``).

    A node that cannot be built because of its input (a bad scene, robot, policy or library:
    :func:`is_input_error`) is not a crash: the reason goes to stderr and the status is
    :data:`START_ERROR_STATUS`, as the ``urplanner`` command line does.

    Whatever ended it, a node with a ``close()`` method (closing a bag, stopping worker
    processes) has it called before ``destroy_node``, with the context still valid; then
    rclpy is shut down. Any other exception propagates after the clean-up.
    """
    interrupts = (interrupts or Interrupts(grace)).install()
    node = None
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = make_node()
        except Exception as exc:
            if not is_input_error(exc):
                raise
            sys.stderr.write(f"[urplanner] cannot start: {exc}\n")
            return START_ERROR_STATUS
        wake = node.create_guard_condition(
            _ignore_guard, callback_group=MutuallyExclusiveCallbackGroup()
        )
        interrupts.wake_with(wake)
        status = run(node)
        return 0 if status is None else int(status)
    except (KeyboardInterrupt, ExternalShutdownException, *stop):
        interrupts.hold()  # at once: no delivery of the signal again from here on
        return interrupted_status
    except RuntimeError:
        # An executor whose context was shut down under it (RCLError "the given context
        # is not valid"): an interrupt too. With the context still valid it is an error.
        if rclpy.ok():
            raise
        return interrupted_status
    finally:
        interrupts.hold()
        interrupts.wake_with(None)
        try:
            if node is not None:
                close = getattr(node, "close", None)
                if callable(close):
                    close()
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
            if not exiting:
                interrupts.uninstall()


def is_input_error(exc: BaseException) -> bool:
    """Whether ``exc`` is an error of the user's input (scene, robot, policy, library,
    a missing file), which the ``urplanner`` command line also reports without a traceback.
    (The modules are imported here only: light nodes need not load them.)"""
    from urplanner_core.agents.policy import PolicyError
    from urplanner_core.robot.model import RobotModelError
    from urplanner_core.scene.scene import SceneError

    kinds = (UserError, SceneError, RobotModelError, PolicyError, FileNotFoundError)
    return isinstance(exc, kinds)


def _ignore_guard() -> None:
    """The wake guard condition's callback: nothing (waking the executor is its job)."""


def main(
    make_node: Callable[[], NodeT], args: list[str] | None = None, **kwargs: object
) -> NoReturn:
    """:func:`run_node` for a node's entry point, then exit with its status.

    After a signal, callback threads that are still running (a long plan on an executor's
    pool thread) would hold the interpreter's exit until they end: they get
    ``EXIT_JOIN_S`` s, then the process exits without waiting for them, after the
    ``atexit`` functions and without the interpreter's teardown (module docs).
    """
    interrupts = Interrupts(kwargs.pop("grace", STOP_GRACE_S))  # type: ignore[arg-type]
    status = run_node(make_node, args, exiting=True, interrupts=interrupts, **kwargs)
    if interrupts.received is not None:
        end = time.monotonic() + EXIT_JOIN_S
        for thread in threading.enumerate():
            if thread is not threading.current_thread() and not thread.daemon:
                thread.join(max(0.0, end - time.monotonic()))
        left = [t.name for t in threading.enumerate() if t.is_alive() and not t.daemon]
        left = [name for name in left if name != threading.current_thread().name]
        if left:
            sys.stderr.write(
                f"[urplanner] stopped on {interrupts.received}; not waiting for the threads "
                f"still running: {', '.join(left)}\n"
            )
        _exit_after_atexit(status)
    sys.exit(status)


def _exit_after_atexit(status: int) -> NoReturn:
    """Run the ``atexit`` functions (logging's flush, multiprocessing's children), flush
    the standard streams and end the process with ``status`` at once (module docs); the
    deadlines still hold meanwhile."""
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # closed or gone: nothing left to lose
                pass
        os._exit(status)


def init(args: list[str] | None = None) -> Interrupts:
    """``rclpy.init`` without rclpy's handlers, SIGINT/SIGTERM handled by
    :class:`Interrupts` (for scripts that spin by hand); returns it (``uninstall`` it)."""
    interrupts = Interrupts().install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    return interrupts
