"""Deployment files, checked statically (no Docker engine or launch here): the Dockerfile's
shebang strategy, ``.dockerignore``, package.xml against the imports, the launch file's
per-run bag and topic list, the RViz config."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "ros2_ws" / "src" / "urplanner_ros"
DOCKERFILE = (ROOT / "docker" / "Dockerfile").read_text()
#: Python module → rosdep key, where they differ.
ROSDEP = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "tf2_ros": "tf2_ros_py",
}


def _run_lines(text: str) -> list[str]:
    """The Dockerfile's RUN instructions, continuation lines joined, comments dropped."""
    lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith("#")]
    joined = re.sub(r"\\\n", " ", "\n".join(lines))
    return [ln for ln in joined.splitlines() if ln.startswith("RUN ")]


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_the_image_builds_with_the_venvs_colcon_so_scripts_run_the_venvs_python():
    runs = _run_lines(DOCKERFILE)
    builds = [r for r in runs if "colcon build" in r]
    assert len(builds) == 1
    build = builds[0]
    # colcon from the venv (its console scripts get the venv's interpreter) ...
    assert re.search(r"(^|\s)/opt/venv/bin/colcon build", build), build
    assert "-DPython3_EXECUTABLE=/opt/venv/bin/python" in build
    # ... and the build fails if a script's shebang is anything else.
    assert "grep -qx '#!/opt/venv/bin/python'" in build
    # apt's colcon is not installed (it would be first on no PATH, but keep it out).
    assert "python3-colcon-common-extensions" not in DOCKERFILE
    installs = " ".join(r for r in runs if "pip install" in r)
    assert "requirements-colcon.txt" in installs and "colcon-common-extensions" in DOCKERFILE
    venv = [r for r in runs if "python3 -m venv" in r]
    assert venv and "--system-site-packages /opt/venv" in venv[0]
    assert re.search(r"^ENV PATH=/opt/venv/bin:\$PATH$", DOCKERFILE, re.MULTILINE)


def test_the_apt_packages_cover_the_ros_dependencies():
    apt = " ".join(r for r in _run_lines(DOCKERFILE) if "apt-get install" in r)
    for package in ("rclpy", "action-msgs", "diagnostic-msgs", "tf2-ros-py", "launch-ros",
                    "ros2launch", "rviz2", "robot-state-publisher"):  # fmt: skip
        assert f"ros-jazzy-{package}" in apt, package


def test_dockerignore_keeps_host_build_outputs_out_and_the_models_in():
    ignore = ROOT / ".dockerignore"
    assert ignore.is_file()
    entries = {ln.strip() for ln in ignore.read_text().splitlines() if ln.strip() and ln[0] != "#"}
    for path in (".venv", "ros2_ws/build", "ros2_ws/install", "ros2_ws/log", ".git", "out"):
        assert path in entries, path
    assert not any(e.startswith(("models", "ros2_ws/src", "requirements")) for e in entries)


def test_package_xml_lists_every_package_the_nodes_and_the_launch_file_import():
    tree = ET.parse(PKG / "package.xml")
    depends = {e.text for tag in ("exec_depend", "depend") for e in tree.iter(tag)}
    sources = [*(PKG / "urplanner_ros").rglob("*.py"), *(PKG / "launch").glob("*.py")]
    imported = set().union(*(_imports(p) for p in sources))
    external = imported - set(sys.stdlib_module_names) - {"urplanner_ros", "__future__"}
    needed = {ROSDEP.get(m, m) for m in external}
    assert needed <= depends, f"missing from package.xml: {sorted(needed - depends)}"
    # The other packages whose executables the launch file starts.
    launch_text = (PKG / "launch" / "demo.launch.py").read_text()
    launched = set(re.findall(r'package="([^"]+)"', launch_text))
    assert launched == {"robot_state_publisher", "rviz2"} and launched <= depends
    # Launch files need the launch tools; rclpy's actions need action_msgs.
    assert {"launch", "launch_ros", "ros2launch", "action_msgs"} <= depends
    # And nothing listed that nothing uses, besides the runtime-only ones.
    unused = depends - needed - {"ros2launch", "action_msgs", "rviz2", "robot_state_publisher"}
    assert unused == set(), unused


def test_the_launch_file_records_a_new_bag_per_run_with_the_demos_topics():
    source = (PKG / "launch" / "demo.launch.py").read_text()
    tree = ast.parse(source)
    # The bag argument defaults to "" and an empty one becomes run_bag_path().
    args = [
        n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") ==
        "DeclareLaunchArgument" and n.args and getattr(n.args[0], "value", "") == "bag"
    ]  # fmt: skip
    assert args and {k.arg: k.value.value for k in args[0].keywords}["default_value"] == ""
    assert "or run_bag_path()" in source
    assert "from urplanner_ros.demo import TOPICS, run_bag_path" in source
    from urplanner_ros.demo import TOPICS, run_bag_path

    assert run_bag_path() != run_bag_path()  # microseconds: two runs never share a bag
    assert {"/robot_description", "/diagnostics"} <= set(TOPICS)
    assert "/urplanner/move_to_pose/_action/feedback" in TOPICS
    setup = (PKG / "setup.py").read_text()
    assert "config/demo.rviz" in setup and "launch/demo.launch.py" in setup


def test_the_rviz_config_shows_the_robot_and_the_markers():
    config = yaml.safe_load((PKG / "config" / "demo.rviz").read_text())
    manager = config["Visualization Manager"]
    displays = {d["Class"]: d for d in manager["Displays"]}
    model = displays["rviz_default_plugins/RobotModel"]
    assert model["Description Topic"]["Value"] == "/robot_description"
    assert model["Description Topic"]["Durability Policy"] == "Transient Local"
    markers = displays["rviz_default_plugins/MarkerArray"]
    assert markers["Topic"]["Value"] == "/urplanner/markers"
    from urplanner_core.scene.scene import load_scene

    assert manager["Global Options"]["Fixed Frame"] == load_scene("default").robot.base_frame
