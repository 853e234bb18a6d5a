"""Orderly shutdown of the long-running nodes: SIGINT and SIGTERM raise KeyboardInterrupt.

rclpy's own signal handler shuts the context down from its signal thread while the
executor may be between its "context ok?" check and building a wait set; the executor then
fails with ``RCLError`` ("the given context is not valid") instead of
ExternalShutdownException, worker threads publish into a dead context, and the
KeyboardInterrupt Python raises as well can land in the middle of the clean-up (e.g. while
the recorder closes its bag). :func:`init` starts rclpy without its handlers and lets both
signals raise KeyboardInterrupt in the main thread instead, so ``main()`` leaves ``spin``
through its ``except`` clause with the context still valid and cleans up in ``finally``.
Every node that uses it has a timer, so the executor's wait returns often enough to notice.
"""

from __future__ import annotations

import signal
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def init(args: list[str] | None = None) -> None:
    """``rclpy.init`` with SIGINT and SIGTERM raising KeyboardInterrupt (see module docs)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None) -> None:
    """A node's ``main()``: :func:`init`, build it, spin until SIGINT/SIGTERM, clean up.

    A node with a ``close()`` method (closing a bag, stopping a worker process) has it
    called before ``destroy_node``, with the context still valid.
    """
    init(args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
