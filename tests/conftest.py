"""Shared pytest set-up: keep any ROS 2 traffic of the tests on this machine, give each
pytest-xdist worker ROS domains of its own, and let the processes the tests start see
SIGINT.

``make test`` runs the suite in two xdist workers (``-n 2 --dist loadfile``: a module's
tests stay in one worker). Worker ``k`` moves ``ROS_DOMAIN_ID`` by :data:`WORKER_SPAN`
``* k``, and :func:`ros_processes.module_domain` picks a module's domain within
``WORKER_SPAN - 1`` of that base, so the two workers' nodes never share a domain.
"""

import os
import signal

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

# A suite started in the background by a non-interactive shell (`make test &`, a CI
# runner's job) inherits SIGINT ignored, and every process it starts would too: a node
# that gets SIGINT before it installs its handlers, or a plain script, would never see
# it. The tests send SIGINT as a terminal or `ros2 launch` does, to processes whose SIGINT
# is in its default state, so the suite puts it back (children then start with SIG_DFL).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

#: Domains between one xdist worker's base and the next's (102 valid domain ids here).
WORKER_SPAN = 51


def _worker_index() -> int:
    name = os.environ.get("PYTEST_XDIST_WORKER", "")  # gw0, gw1, ...; unset without xdist
    return int(name[2:]) if name.startswith("gw") and name[2:].isdigit() else 0


#: Holds this worker's base domain, kept apart from ROS_DOMAIN_ID (which some test modules
#: set for their in-process nodes): ros_processes.module_domain counts from it.
BASE_ENV = "URPLANNER_TEST_DOMAIN_BASE"


def _move_domain() -> None:
    base = int(os.environ.get("ROS_DOMAIN_ID") or os.getpid() % 50 + 1)
    base = (base + WORKER_SPAN * _worker_index()) % 102
    os.environ["ROS_DOMAIN_ID"] = str(base)
    os.environ[BASE_ENV] = str(base)


_move_domain()
