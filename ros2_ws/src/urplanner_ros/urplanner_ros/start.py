"""Every node's console script: a stop signal while the node's modules load ends it at once.

Until a node's ``main()`` handles SIGINT itself (:mod:`urplanner_ros.shutdown`), Python's
default handler raises KeyboardInterrupt wherever the main thread is, and for the first
seconds that is inside the imports of torch, scipy, pinocchio and numba. Raised inside a
compiled module's initialization it comes out as ``ImportError: initialization failed``:
a page of traceback and exit status 1 for a plain Ctrl-C (seen with ``planner_server``
stopped 2.6 s after its start on a loaded machine). So each console script imports its
node's module with SIGINT and SIGTERM set to end the process at once with the signal's
default action (nothing has started that needs a clean-up: no node, no worker, no file
being written), then restores the handlers it found and runs the module's ``main()``.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from functools import partial
from types import FrameType

#: The signals that stop a node while it loads.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _stop_now(signum: int, frame: FrameType | None) -> None:
    """End the process with ``signum``'s default action, saying so on stderr."""
    name = signal.Signals(signum).name
    try:
        sys.stderr.write(f"[urplanner] {name} while starting: stopped\n")
        sys.stderr.flush()
    finally:
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)


def run(module: str) -> None:
    """Import ``module`` (a dotted name) with the stop signals ending the process at once,
    then call its ``main()`` with the handlers that were in place before."""
    saved = {sig: signal.signal(sig, _stop_now) for sig in STOP_SIGNALS}
    try:
        main = importlib.import_module(module).main
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
    main()


# Each console script's function: ``run`` of its node's module.
urplanner_ping = partial(run, "urplanner_ros.ping")
replanner = partial(run, "urplanner_ros.replanner")
trainer = partial(run, "urplanner_ros.trainer_node")
fake_arm = partial(run, "urplanner_ros.fake_arm")
basket = partial(run, "urplanner_ros.basket")
task_executive = partial(run, "urplanner_ros.task_executive")
pick_place = partial(run, "urplanner_ros.pick_place")
recorder = partial(run, "urplanner_ros.recorder")
urplanner_demo = partial(run, "urplanner_ros.demo")
planner_server = partial(run, "urplanner_ros.planner_server")
description_publisher = partial(run, "urplanner_ros.description_publisher")
urplanner_move = partial(run, "urplanner_ros.move_client")
