"""A node for tests/ros/test_stop_signals.py, run as a subprocess: ``signal_probe.py MODE``.

It goes through :func:`urplanner_ros.shutdown.main` like every node's entry point and prints
one line per phase it reaches (``constructing``, ``spinning``, ``in callback``, ``closed``),
so the test knows where a signal landed. Modes:

- ``construct``: building the node never ends (a Python loop);
- ``spin``: a node without a timer spins (only the signal machinery can wake it);
- ``callback``: a callback of the main thread runs a long Python loop;
- ``worker``: a callback on another thread of a multi-threaded executor blocks in a sleep;
- ``hang``: the node's ``close()`` never returns (the deadline must end the process);
- ``gil``: ``close()`` sleeps in a C call that holds the GIL (no Python thread can run:
  faulthandler's watchdog must end the process);
- ``teardown``: an object that lives until the interpreter's teardown blocks forever when
  it is destroyed, and an ``atexit`` function says ``at exit``;
- ``swallow``: building the node swallows the first KeyboardInterrupt (as Python does for
  one raised inside a ctypes callback, e.g. numba's object cache while a kernel loads),
  says ``swallowed`` and goes on to spin: the signal must be delivered again.
"""

from __future__ import annotations

import atexit
import ctypes
import sys
import threading
import time

import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from urplanner_ros import shutdown

MODE = sys.argv[1]


def say(text: str) -> None:
    print(text, flush=True)


class Probe(Node):
    def __init__(self) -> None:
        say("constructing")
        if MODE == "construct":
            while True:
                sum(range(1000))
        if MODE == "swallow":
            try:
                say("swallowing")  # inside the try: the signal may come from here on
                while True:
                    sum(range(1000))
            except KeyboardInterrupt:
                say("swallowed")
        super().__init__("signal_probe")
        if MODE in ("callback", "worker"):
            self._gc = self.create_guard_condition(self._long)
            self._gc.trigger()

    def _long(self) -> None:
        say("in callback")
        if MODE == "callback":
            while True:
                sum(range(1000))
        time.sleep(3600.0)

    def close(self) -> None:
        say("closed")
        if MODE == "hang":
            threading.Event().wait()
        if MODE == "gil":
            ctypes.PyDLL(None).sleep(3600)  # a PyDLL call keeps the GIL


class Lingering:
    """Destroyed only in the interpreter's teardown (a module global), where it blocks."""

    def __del__(self) -> None:
        threading.Event().wait()


def run(node: Probe) -> None:
    say("spinning")
    if MODE == "worker":
        executor = MultiThreadedExecutor(num_threads=2)
        executor.add_node(node)
        try:
            executor.spin()
        finally:
            executor.shutdown(timeout_sec=0.5)
    else:
        rclpy.spin(node)


if MODE == "teardown":
    LINGERING = Lingering()
    atexit.register(say, "at exit")

if __name__ == "__main__":
    shutdown.main(Probe, [], run=run, grace=float(sys.argv[2]) if len(sys.argv) > 2 else 6.0)
