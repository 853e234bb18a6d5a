"""Every node's ``main()``: :func:`run_node`, and SIGINT and SIGTERM raising KeyboardInterrupt.

:func:`run_node` starts rclpy, builds the node, runs it (spins it, or a node's own blocking
loop), ends quietly on SIGINT/SIGTERM or a shutdown of the context, cleans up and returns
the exit status; the node modules only say what differs (executor, exit status, what
ends a run).

rclpy's own signal handler shuts the context down from its signal thread while the
executor may be between its "context ok?" check and building a wait set; the executor then
fails with ``RCLError`` ("the given context is not valid") instead of
ExternalShutdownException, worker threads publish into a dead context, and the
KeyboardInterrupt Python raises as well can land in the middle of the clean-up (e.g. while
the recorder closes its bag). :func:`init` starts rclpy without its handlers and lets both
signals raise KeyboardInterrupt in the main thread instead, so the node leaves ``spin``
with the context still valid and is cleaned up after. A node started so needs a timer (or
a loop in Python), so that the executor's wait returns often enough to notice; the ones
without (``planner_server``, ``task_executive``, ``urplanner_ping``) keep rclpy's handlers
(``rclpy_signals=True``), whose guard condition wakes the executor.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

NodeT = TypeVar("NodeT", bound=Node)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def init(args: list[str] | None = None) -> None:
    """``rclpy.init`` with SIGINT and SIGTERM raising KeyboardInterrupt (see module docs)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


def run_node(
    make_node: Callable[[], NodeT],
    args: list[str] | None = None,
    *,
    run: Callable[[NodeT], int | None] = rclpy.spin,
    rclpy_signals: bool = False,
    stop: tuple[type[BaseException], ...] = (),
    interrupted_status: int = 0,
) -> int:
    """A node's ``main()``: start rclpy, build the node, run it, clean up; the exit status.

    Args:
        make_node: builds the node (after rclpy is started).
        args: command-line arguments for ``rclpy.init`` (``None``: ``sys.argv``).
        run: runs the node until it is done, returning the exit status (``None``: 0);
            default ``rclpy.spin``, which returns only on a shutdown.
        rclpy_signals: start rclpy with its own signal handlers instead of :func:`init`'s
            (see the module docs).
        stop: further exceptions that end a run as an interrupt does (e.g. a node's own
            "stopped between episodes").
        interrupted_status: the exit status when SIGINT/SIGTERM (KeyboardInterrupt), a
            shutdown of the context (ExternalShutdownException, or the RuntimeError an
            executor raises when the context was shut down under it) or one of ``stop``
            ended it.

    Whatever ended it, a node with a ``close()`` method (closing a bag, stopping a worker
    process) has it called before ``destroy_node``, with the context still valid; then
    rclpy is shut down. Any other exception propagates after the clean-up.
    """
    if rclpy_signals:
        rclpy.init(args=args)
    else:
        init(args)
    node = None
    try:
        node = make_node()
        status = run(node)
        return 0 if status is None else int(status)
    except (KeyboardInterrupt, ExternalShutdownException, *stop):
        return interrupted_status
    except RuntimeError:
        # rclpy's own handler shut the context down while the executor built a wait set
        # (RCLError "the given context is not valid", module docs): an interrupt too. With
        # the context still valid it is a real error.
        if rclpy.ok():
            raise
        return interrupted_status
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
