"""Shared pytest set-up: keep any ROS 2 traffic of the tests on this machine."""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
