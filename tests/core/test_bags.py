"""Bag writer durability (SIGKILL mid-write), recovery of footer-less MCAP, the analysis."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from urplanner_core.bags.analyze import (
    TrajectoryReport,
    analyze_bag,
    analyze_trajectory,
    format_table,
    write_outputs,
)
from urplanner_core.bags.reader import is_complete, open_bag, recover_mcap
from urplanner_core.bags.types import (
    MOVE_FEEDBACK,
    MOVE_FEEDBACK_MESSAGE,
    TRAINING_STATUS,
    exact_cdr,
    qos,
    typestore,
)
from urplanner_core.bags.writer import BagWriter
from urplanner_core.scene.scene import load_scene

TS = typestore()
T = TS.types


def _header(sec: int = 0) -> object:
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0), frame_id=""
    )


def _status(i: int) -> object:
    return T[TRAINING_STATUS](
        header=_header(i), run_id="r", algorithm="TD3", scene="default", episode=i,
        total_episodes=9, steps=10 * i, episode_reward=-float(i), success=i % 2 == 0,
        rolling_success_rate=0.5, position_error=0.1, orientation_error=0.2, collisions=0,
        critic_loss=1.0, actor_loss=2.0, eta=0.0, elapsed=float(i),
    )  # fmt: skip


def _trajectory(q: np.ndarray, times: np.ndarray, sec: int = 0) -> object:
    P = T["trajectory_msgs/msg/JointTrajectoryPoint"]
    D = T["builtin_interfaces/msg/Duration"]
    points = [
        P(positions=row, velocities=np.zeros(0), accelerations=np.zeros(0), effort=np.zeros(0),
          time_from_start=D(sec=int(t), nanosec=int(round((t % 1) * 1e9))))
        for row, t in zip(q, times, strict=True)
    ]  # fmt: skip
    scene = load_scene("default")
    return T["trajectory_msgs/msg/JointTrajectory"](
        header=_header(sec), joint_names=list(scene.robot.joint_names), points=points
    )


def test_writer_round_trip_and_metadata(tmp_path):
    with BagWriter(tmp_path / "b") as bag:
        bag.add_topic("/status", TRAINING_STATUS, qos())
        bag.add_topic("/js", "sensor_msgs/msg/JointState", qos(reliable=False))
        for i in range(5):
            bag.write_message("/status", 1000 + i, _status(i))
    assert is_complete(tmp_path / "b" / "b.mcap")
    with AnyReader([tmp_path / "b"], default_typestore=TS) as reader:
        got = [reader.deserialize(raw, c.msgtype).episode for c, _, raw in reader.messages()]
        qos_js = next(c for c in reader.connections if c.topic == "/js").ext.offered_qos_profiles
    assert got == list(range(5))
    assert qos_js[0].reliability.name == "BEST_EFFORT"
    with pytest.raises(KeyError):
        BagWriter(tmp_path / "c").write("/nope", 0, b"")


def test_bag_survives_sigkill(tmp_path):
    """A writer killed between checkpoints leaves a bag rosbags opens without repair."""
    script = textwrap.dedent(
        f"""
        import os, signal
        from urplanner_core.bags.writer import BagWriter
        from urplanner_core.bags.types import TRAINING_STATUS, typestore
        T = typestore().types
        H = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                     frame_id="")
        bag = BagWriter({str(tmp_path / "k")!r}, checkpoint_period=3600)
        bag.add_topic("/status", TRAINING_STATUS)
        for i in range(30):
            bag.write_message("/status", i + 1, T[TRAINING_STATUS](
                header=H, run_id="r", algorithm="a", scene="s", episode=i, total_episodes=30,
                steps=i, episode_reward=0.0, success=False, rolling_success_rate=0.0,
                position_error=0.0, orientation_error=0.0, collisions=0, critic_loss=0.0,
                actor_loss=0.0, eta=0.0, elapsed=0.0))
            if i == 19:
                bag.checkpoint()
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], timeout=60, env=dict(os.environ))
    assert proc.returncode == -signal.SIGKILL
    bag = tmp_path / "k"
    assert (bag / "metadata.yaml").is_file() and is_complete(bag / "k.mcap")
    for source in (bag, bag / "k.mcap"):
        with AnyReader([source], default_typestore=TS) as reader:
            episodes = [reader.deserialize(r, c.msgtype).episode for c, _, r in reader.messages()]
        assert episodes == list(range(20))  # the 10 after the last checkpoint are lost


def test_recover_footerless_mcap(tmp_path):
    """rosbags' own writer, never closed: no footer; open_bag recovers a temporary copy."""
    writer = Writer(tmp_path / "raw", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection("/status", TRAINING_STATUS, typestore=TS)
    for i in range(3):
        writer.write(conn, i + 1, TS.serialize_cdr(_status(i), TRAINING_STATUS))
    writer.storage.close_chunk()
    writer.storage.bio.write(b"\x06" + (500).to_bytes(8, "little") + b"cut")  # torn record
    writer.storage.bio.flush()
    mcap = tmp_path / "raw" / "raw.mcap"
    assert not is_complete(mcap) and not (tmp_path / "raw" / "metadata.yaml").exists()
    with open_bag(tmp_path / "raw") as reader:
        assert [TS.deserialize_cdr(r, c.msgtype).episode for c, _, r in reader.messages()] == [
            0,
            1,
            2,
        ]
    assert recover_mcap(mcap, tmp_path / "fixed.mcap") >= 3
    assert is_complete(tmp_path / "fixed.mcap")


def test_exact_cdr_trims_trailing_bytes():
    data = bytes(TS.serialize_cdr(_status(3), TRAINING_STATUS))
    assert exact_cdr(TS, TRAINING_STATUS, data + b"\xfa\x7f\x00\x00\x70\x01\x11\xbf") == data


def test_analysis_of_a_synthetic_bag(tmp_path):
    scene = load_scene("default")
    q0 = scene.start_configuration
    times = np.linspace(0.0, 2.0, 21)
    s = (3 * (times / 2) ** 2 - 2 * (times / 2) ** 3)[:, None]
    q = q0 + s * np.array([0.0, -0.3, 0.0, 0.3, 0.0, 0.0, 0.0])
    goal = T["geometry_msgs/msg/PoseStamped"](
        header=_header(),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    tcp = scene.robot.tcp_pose(q[-1])
    goal.pose.position.x, goal.pose.position.y, goal.pose.position.z = tcp[:3, 3]
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(tcp[:3, :3]).as_quat()
    goal.pose.orientation = T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
    goal.header.frame_id = scene.robot.base_frame
    with BagWriter(tmp_path / "a") as bag:
        bag.add_topic("/goal", "geometry_msgs/msg/PoseStamped")
        bag.add_topic("/x/planned_trajectory", "trajectory_msgs/msg/JointTrajectory")
        bag.add_topic("/cmd", "trajectory_msgs/msg/JointTrajectory")
        bag.add_topic("/status", TRAINING_STATUS)
        bag.write_message("/goal", 10, goal)
        bag.write_message("/x/planned_trajectory", 20, _trajectory(q, times))
        bag.write_message("/cmd", 30, _trajectory(q, times))
        for i in range(3):
            bag.write_message("/status", 40 + i, _status(i))
    analysis = analyze_bag(tmp_path / "a", scene)
    (report,) = analysis.trajectories  # /cmd is not a planned-trajectory topic
    assert report.topic == "/x/planned_trajectory" and report.points == 21
    assert report.duration == pytest.approx(2.0)
    assert report.position_error == pytest.approx(0.0, abs=1e-6) and report.success
    assert 0 < report.peak_velocity_ratio < 1 and report.tcp_length > 0.05
    assert [r["episode"] for r in analysis.training] == [0, 1, 2]
    assert len(analyze_bag(tmp_path / "a", scene, topics=["/cmd"]).trajectories) == 1
    assert "successful: 1" in format_table(analysis)
    paths = write_outputs(scene, analysis, tmp_path / "a", tmp_path / "out")
    assert set(paths) == {"trajectories.csv", "trajectories.png", "training.csv", "training.png"}


def test_stamped_plans_take_the_goal_with_their_stamp(tmp_path):
    """Replanner convention: a plan carries its goal's stamp; a goal missing from the bag
    (sent before the recorder subscribed) leaves the plan's goal unknown, not the last one
    of another topic."""
    scene = load_scene("default")
    q0 = scene.start_configuration
    times = np.linspace(0.0, 1.0, 11)
    q = q0 + (times / times[-1])[:, None] * np.array([0.0, -0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
    tcp = scene.robot.tcp_pose(q[-1])

    def pose_msg(sec: int, offset: float) -> object:
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(tcp[:3, :3]).as_quat()
        msg = T["geometry_msgs/msg/PoseStamped"](
            header=_header(sec),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](
                    x=tcp[0, 3] + offset, y=tcp[1, 3], z=tcp[2, 3]
                ),
                orientation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
            ),
        )
        msg.header.frame_id = scene.robot.base_frame
        return msg

    with BagWriter(tmp_path / "b") as bag:
        bag.add_topic("/task/goal", "geometry_msgs/msg/PoseStamped")
        bag.add_topic("/goal", "geometry_msgs/msg/PoseStamped")
        bag.add_topic("/r/planned_trajectory", "trajectory_msgs/msg/JointTrajectory")
        # Another topic's goal, 10 cm off, before everything.
        bag.write_message("/task/goal", 5, pose_msg(1, 0.10))
        # Plan for goal stamp 2 s, whose goal the bag never received ...
        bag.write_message("/r/planned_trajectory", 10, _trajectory(q, times, sec=2))
        # ... then goal 3 s (exact) and its plan.
        bag.write_message("/goal", 20, pose_msg(3, 0.0))
        bag.write_message("/r/planned_trajectory", 30, _trajectory(q, times, sec=3))
    first, second = analyze_bag(tmp_path / "b", scene).trajectories
    assert first.note == "goal not in bag" and math.isnan(first.position_error)
    assert first.success  # judged collision-free and within limits, without a goal
    assert second.note == "" and second.position_error == pytest.approx(0.0, abs=1e-6)
    assert second.success


def test_unmeasurable_trajectories_are_reported_by_field():
    """An empty trajectory and one missing joints: what is known, NaN for the rest."""
    scene = load_scene("default")
    empty = _trajectory(np.zeros((0, 7)), np.zeros(0))
    report = analyze_trajectory(scene, "/t", 3, 1.5, empty, None)
    assert (report.topic, report.index, report.time, report.points) == ("/t", 3, 1.5, 0)
    assert report.duration == 0.0 and report.tcp_length == 0.0 and report.note == "empty"
    assert report.within_limits and report.collision_free and not report.success
    q = np.tile(scene.start_configuration, (2, 1))
    wrong = _trajectory(q, np.array([0.0, 1.0]))
    wrong.joint_names = ["a", *wrong.joint_names[1:]]
    report = analyze_trajectory(scene, "/t", 4, 2.0, wrong, None)
    assert report.points == 2 and "missing" in report.note and math.isnan(report.duration)
    assert not (report.within_limits or report.collision_free or report.success)
    measured = [
        report.duration, report.tcp_length, report.min_clearance, report.peak_velocity_ratio,
        report.peak_acceleration_ratio, report.position_error, report.orientation_error,
    ]  # fmt: skip
    assert all(math.isnan(v) for v in measured)
    with pytest.raises(TypeError):
        TrajectoryReport("/t", 0, 0.0, 0, *[0.0] * 7, True, True, True)  # keywords only


def _feedback(goal: int, phase: str, distance: float, planned: float) -> object:
    uuid = np.zeros(16, dtype=np.uint8)
    uuid[0] = goal
    return T[MOVE_FEEDBACK_MESSAGE](
        goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=uuid),
        feedback=T[MOVE_FEEDBACK](
            phase=phase, time_left=0.0, position_distance=distance, orientation_distance=0.01,
            planned_position_error=planned,
        ),
    )  # fmt: skip


def test_executions_from_the_action_feedback(tmp_path):
    """Each goal's last feedback is its outcome: executed vs planned final error."""
    topic = "/urplanner/move_to_pose/_action/feedback"
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic(topic, MOVE_FEEDBACK_MESSAGE, qos())
        for i, (goal, phase, distance, planned) in enumerate(
            [
                (1, "planning", 0.0, 0.0),
                (1, "executing", 0.30, 0.0002),
                (1, "succeeded", 0.0005, 0.0002),
                (2, "executing", 0.20, 0.0001),
                (2, "canceled", 0.10, 0.0001),
            ]
        ):
            bag.write_message(topic, (i + 1) * 10**9, _feedback(goal, phase, distance, planned))
    analysis = analyze_bag(tmp_path / "bag", load_scene("default"))
    first, second = analysis.executions
    assert (first.goal, first.outcome, first.feedback) == (0, "succeeded", 3)
    assert first.executed_position_error == 0.0005 and first.planned_position_error == 0.0002
    assert (second.goal, second.outcome, second.feedback) == (1, "canceled", 2)
    table = format_table(analysis)
    assert "executions: 2 goals (1 succeeded, 1 canceled)" in table
    assert "executed final error mean 0.50 mm vs planned 0.20 mm" in table
    paths = write_outputs(load_scene("default"), analysis, tmp_path / "bag", tmp_path / "out")
    assert paths["executions.csv"].read_text().count("\n") == 3
