"""trainer node as a subprocess: SIGKILL it mid-run, then read its bag back with rosbags."""

from __future__ import annotations

import json
import signal
import time

import pytest

#: Starts worker processes, nodes or trainings: left out of `make test-fast`.
pytestmark = pytest.mark.slow

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.trainer_node", reason="urplanner_ros not built")

from ros_processes import Executables, module_domain  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402

from urplanner_core.bags.analyze import analyze_bag  # noqa: E402
from urplanner_core.bags.types import TRAINING_STATUS, typestore  # noqa: E402
from urplanner_core.scene.scene import load_scene  # noqa: E402


def _status_count(bag) -> int:
    if not (bag / "metadata.yaml").exists():
        return 0
    with Reader(bag) as reader:
        return sum(c.msgcount for c in reader.connections if c.msgtype == TRAINING_STATUS)


def test_bag_readable_after_sigkill(tmp_path):
    exes = Executables(module_domain(__name__), tmp_path)
    out = tmp_path / "run"
    bag = out / "bag"
    proc = exes.start(
        "trainer",
        "--episodes", "500", "--max-steps", "20", "--set", "warmup_steps=16",
        "--sample-every", "2", "--checkpoint-every", "1000", "--out", str(out), "--no-progress",
    )  # fmt: skip
    try:
        end = time.monotonic() + 45.0
        while _status_count(bag) < 4:
            assert proc.poll() is None, exes.log("trainer")
            assert time.monotonic() < end, "no 4 status messages in 45 s:\n" + exes.log("trainer")
            time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        exes.stop_all()
    assert proc.returncode == -signal.SIGKILL

    # rosbags reads the directory (metadata.yaml) and the bare .mcap alike.
    for source in (bag, bag / "bag.mcap"):
        with AnyReader([source], default_typestore=typestore()) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            assert topics["/trainer/status"] == TRAINING_STATUS
            assert topics["/trainer/markers"] == "visualization_msgs/msg/MarkerArray"
            statuses, paths, markers = [], 0, 0
            for conn, _, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == "/trainer/status":
                    statuses.append(msg)
                elif conn.topic == "/trainer/episode_trajectory":
                    paths += 1
                    assert len(msg.points) >= 2
                elif conn.topic == "/trainer/markers":
                    markers += 1
                    assert len(msg.markers) >= 5
        assert len(statuses) >= 4 and markers == 1 and paths >= 1
        assert [s.episode for s in statuses] == list(range(len(statuses)))
        assert all(s.total_episodes == 500 and s.scene == "default" for s in statuses)
        assert statuses[-1].steps == 20 * len(statuses)

    analysis = analyze_bag(bag, load_scene("default"))
    assert len(analysis.training) == len(statuses)
    assert len(analysis.trajectories) == paths


def test_trainer_node_takes_the_expert_options(tmp_path):
    """--expert rl --use dc: the node builds the expert memory like `urplanner train`."""
    exes = Executables(module_domain(__name__), tmp_path)
    out = tmp_path / "run_dc"
    proc = exes.start(
        "trainer",
        "--episodes", "2", "--max-steps", "15", "--set", "warmup_steps=8",
        "--expert", "rl", "--use", "dc", "--demos-per-area", "1", "--expert-policy", "default",
        "--expert-period", "5", "--out", str(out), "--no-progress",
    )  # fmt: skip
    try:
        assert proc.wait(180) == 0, exes.log("trainer")
    finally:
        exes.stop_all()
    report = json.loads((out / "expert" / "expert.json").read_text())
    assert report["key"]["setup"]["source"] == "rl"
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2
    # Eq. 5.6: expert rows enter the batches once t >= T_B.
    assert rows[-1]["expert_rows"] > 0
    with Reader(out / "bag") as reader:
        assert sum(c.msgcount for c in reader.connections if c.msgtype == TRAINING_STATUS) == 2
