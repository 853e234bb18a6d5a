"""Helpers of the tests that run URPlanner executables as subprocesses.

Each test module gets its own ROS domain (:func:`module_domain`); the executables are the
ones colcon installed (``<prefix>/lib/urplanner_ros``), started with the same environment
as ``urplanner_demo`` gives them and stopped SIGINT → SIGTERM → SIGKILL.
"""

from __future__ import annotations

import os
import subprocess
import time
import zlib
from collections.abc import Callable
from pathlib import Path

from urplanner_ros.demo import _stop, find_executable


def module_domain(module: str) -> int:
    """A ROS_DOMAIN_ID for one test module, offset from the run's (``make test`` sets it)."""
    # The worker's base (conftest.py), not ROS_DOMAIN_ID, which modules set for their nodes.
    base = int(
        os.environ.get("URPLANNER_TEST_DOMAIN_BASE")
        or os.environ.get("ROS_DOMAIN_ID")
        or os.getpid() % 50 + 1
    )
    # Within 1..49 of the base: an xdist worker's base is 51 from the other's (conftest.py).
    return (base + 1 + zlib.crc32(module.encode()) % 49) % 102


def ros_env(domain: int) -> dict[str, str]:
    """This environment with LOCALHOST discovery and ``domain``."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1"
    )
    return env


class Executables:
    """Starts executables with one environment; :meth:`stop_all` ends every one of them."""

    def __init__(self, domain: int, logs: Path) -> None:
        self.env = ros_env(domain)
        self.logs = logs
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.logs / f"{name}.log").open("w")
        proc = subprocess.Popen(
            [str(find_executable(name)), *args],
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text()

    def stop(self, name: str) -> int:
        return _stop(self.procs.pop(name), 10.0, 5.0)

    def stop_all(self) -> None:
        for name in list(self.procs):
            self.stop(name)


def wait_for(condition: Callable[[], bool], timeout: float, spin: Callable[[], None]) -> bool:
    """Spin until ``condition()`` or ``timeout`` seconds pass; returns the condition."""
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            return False
        spin()
    return True
