"""``trainer``: ``urplanner train`` as a ROS node, with a live status topic and a rosbag2 bag.

Takes exactly ``urplanner train``'s options (``trainer --out runs/x --episodes 300 ...``;
``--ros-args`` are split off first) plus ``--bag`` (default ``OUT/bag``, or ``OUT/bag_N`` if
that exists) and ``--sample-every`` (episodes between recorded sample trajectories). After
every episode it publishes ``urplanner_msgs_py/msg/TrainingStatus`` on ``~/status``; every
``--sample-every`` episodes (and the first) the episode's joint path, time-parameterized
within the robot's limits, on ``~/episode_trajectory`` and its goal on ``~/episode_goal``;
the scene markers once on ``~/markers`` (latched). All of it also goes, serialized as
published, into a rosbag2 MCAP bag (:class:`~urplanner_core.bags.writer.BagWriter`),
checkpointed after every episode, so a killed run leaves a readable bag.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.utilities import remove_ros_args
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from urplanner_core.agents.episodes import EpisodeTap
from urplanner_core.bags.types import TRAINING_STATUS, exact_cdr
from urplanner_core.bags.types import qos as bag_qos
from urplanner_core.bags.writer import BagWriter
from urplanner_core.planning.timing import TimingError, time_parameterize
from urplanner_core.scene.scene import load_scene
from urplanner_core.training import cli as train_cli
from urplanner_core.training.experiment import build_trainer
from urplanner_core.training.trainer import check_out
from urplanner_msgs_py.msg import TrainingStatus
from urplanner_ros import conversions, shutdown

#: Joint limit scaling of the recorded sample trajectories (MoveIt's default).
SAMPLE_SCALING = 0.25


class _Stopped(Exception):
    """ROS was shut down (SIGINT/SIGTERM) between episodes."""


def build_parser() -> argparse.ArgumentParser:
    """``urplanner train``'s parser plus the node's own options."""
    sub = argparse.ArgumentParser(prog="trainer").add_subparsers(dest="command")
    train_cli.add_parser(sub)
    parser = sub.choices["train"]
    parser.prog = "trainer"
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("--bag", type=Path, help="bag directory (default OUT/bag)")
    parser.add_argument("--sample-every", type=int, default=10, help="episodes per sample path")
    parser.add_argument("--run-id", default="", help="run identifier (default: OUT's name)")
    return parser


def fresh_bag_path(out: Path) -> Path:
    """``out/bag``, or ``out/bag_N`` for the first N that does not exist yet."""
    path, n = out / "bag", 0
    while path.exists():
        n += 1
        path = out / f"bag_{n}"
    return path


class TrainerNode(Node):
    """Runs a :class:`~urplanner_core.training.trainer.Trainer`, publishing as it goes."""

    def __init__(self, args: argparse.Namespace, **kwargs: object) -> None:
        super().__init__("trainer", **kwargs)
        if args.sample_every < 1:
            raise ValueError("trainer: --sample-every must be >= 1")
        self.args = args
        # Refuse a run directory the run may not use before the bag is opened in it.
        check_out(Path(args.out), args.resume, getattr(args, "overwrite", False))
        self.scene = load_scene(args.scene)
        # The same Trainer as `urplanner train`, with --expert's memory or BC hybrid.
        self.trainer = build_trainer(
            self.scene,
            train_cli.experiment_config(args),
            on_episode=self._on_episode,
            progress=not args.no_progress,
        )
        self.tap = EpisodeTap(self.trainer.env)
        self.run_id = args.run_id or Path(args.out).resolve().name
        self.frame = self.scene.robot.base_frame

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.status_pub = self.create_publisher(TrainingStatus, "~/status", reliable)
        self.path_pub = self.create_publisher(JointTrajectory, "~/episode_trajectory", reliable)
        self.goal_pub = self.create_publisher(PoseStamped, "~/episode_goal", reliable)
        self.marker_pub = self.create_publisher(MarkerArray, "~/markers", latched)

        Path(args.out).mkdir(parents=True, exist_ok=True)
        self.bag_path = args.bag or fresh_bag_path(Path(args.out))
        self.bag = BagWriter(self.bag_path)
        self.bag.add_topic(self.status_pub.topic_name, TRAINING_STATUS, bag_qos())
        self.bag.add_topic(
            self.path_pub.topic_name, "trajectory_msgs/msg/JointTrajectory", bag_qos()
        )
        self.bag.add_topic(self.goal_pub.topic_name, "geometry_msgs/msg/PoseStamped", bag_qos())
        self.bag.add_topic(
            self.marker_pub.topic_name,
            "visualization_msgs/msg/MarkerArray",
            bag_qos(depth=1, transient_local=True),
        )
        markers = conversions.scene_markers(self.scene, self.frame)
        self._send(self.marker_pub, markers)
        self.bag.checkpoint()
        self.get_logger().info(
            f"training {self.trainer.agent.config.name} on '{self.scene.name}' for "
            f"{args.episodes} episodes; status on {self.status_pub.topic_name}, bag "
            f"{self.bag_path}"
        )

    def _send(self, publisher: object, msg: object) -> None:
        publisher.publish(msg)
        topic = publisher.topic_name
        data = exact_cdr(self.bag.typestore, self.bag.topics[topic], serialize_message(msg))
        self.bag.write(topic, time.time_ns(), data)

    def run(self) -> None:
        """Train (blocking); returns when done or raises ``_Stopped`` after a shutdown."""
        self.trainer.run(
            resume=self.args.resume,
            progress=not self.args.no_progress,
            overwrite=getattr(self.args, "overwrite", False),
        )

    def _on_episode(self, row: dict[str, object]) -> None:
        if not self.context.ok():
            raise _Stopped
        now = self.get_clock().now().to_msg()
        msg = TrainingStatus(
            run_id=self.run_id,
            algorithm=self.trainer.agent.config.name,
            scene=self.scene.name,
            episode=int(row["episode"]) - 1,
            total_episodes=self.trainer.config.episodes,
            steps=int(row["total_steps"]),
            episode_reward=float(row["reward"]),
            success=bool(row["success"]),
            rolling_success_rate=float(row["rolling_success"]),
            position_error=float(row["position_error"]),
            orientation_error=float(row["orientation_error"]),
            collisions=int(row["collisions"]),
            critic_loss=_float(row["critic_loss"]),
            actor_loss=_float(row["actor_loss"]),
            eta=float(row["eta"]),
            elapsed=float(row["wall_time"]),
        )
        msg.header.stamp = now
        self._send(self.status_pub, msg)
        if (int(row["episode"]) - 1) % self.args.sample_every == 0:
            self._send_sample(now)
        self.bag.checkpoint()

    def _send_sample(self, stamp: object) -> None:
        goal = PoseStamped()
        goal.header.stamp = stamp
        goal.header.frame_id = self.frame
        goal.pose = conversions.matrix_to_pose(self.tap.base_T_goal)
        self._send(self.goal_pub, goal)
        try:
            timed = time_parameterize(
                self.scene.robot, self.tap.path, SAMPLE_SCALING, SAMPLE_SCALING
            )
        except (TimingError, ValueError) as exc:
            self.get_logger().warning(f"sample episode not recorded: {exc}")
            return
        traj = conversions.trajectory_to_msg(timed, self.frame)
        traj.header.stamp = stamp
        self._send(self.path_pub, traj)

    def close(self) -> None:
        """Close the bag (summary + final metadata.yaml)."""
        self.bag.close()


def _float(value: object) -> float:
    return math.nan if value is None else float(value)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``trainer``."""
    argv = sys.argv if args is None else args
    options = build_parser().parse_args(remove_ros_args(argv)[1:])
    shutdown.main(lambda: TrainerNode(options), argv, run=TrainerNode.run, stop=(_Stopped,))


if __name__ == "__main__":
    main()
