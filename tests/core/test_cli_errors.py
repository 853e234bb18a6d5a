"""The command line's user errors print one clean line, however the CLI is started."""

from __future__ import annotations

import subprocess
import sys

import pytest

from urplanner_core.cli import UserError, main
from urplanner_core.errors import UserError as CoreUserError


def test_user_error_is_one_class():
    assert UserError is CoreUserError


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "planners", "--planners", "bogus"],
        ["bench", "pipeline", "--goals", "0"],
    ],
)
@pytest.mark.slow
def test_python_dash_m_gives_the_clean_error(argv):
    proc = subprocess.run(
        [sys.executable, "-m", "urplanner_core.cli", *argv],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    assert "urplanner: error:" in proc.stderr and "Traceback" not in proc.stderr


def test_in_process_gives_the_same_error(capsys):
    assert main(["bench", "pipeline", "--goals", "0"]) == 2
    assert "--goals must be >= 1" in capsys.readouterr().err


@pytest.mark.slow
def test_building_the_cli_loads_no_ros():
    # With the workspace sourced the ROS benchmarks register, still without rclpy.
    code = (
        "import sys; from urplanner_core.cli import build_parser; build_parser(); "
        "ros = {'rclpy', 'urplanner_msgs_py'}; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ros))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize("name", ["service", "replanner"])
def test_ros_benchmarks_without_the_ros_package_say_so(name, monkeypatch, capsys):
    for module in [m for m in sys.modules if m.split(".")[0] == "urplanner_ros"]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setitem(sys.modules, "urplanner_ros", None)  # import → ModuleNotFoundError
    assert main(["bench", name, "--help"]) == 2
    err = capsys.readouterr().err
    assert f"`urplanner bench {name}` needs the ROS package urplanner_ros" in err
    assert "source ros2_ws/install/setup.bash" in err
