"""``urplanner bag analyze PATH``: trajectories and training curves from a rosbag2 MCAP bag.

Reads any rosbag2 MCAP bag (ours, or one from ``ros2 bag record``; a bag whose writer was
killed is recovered, see :mod:`urplanner_core.bags.reader`) and reports:

* per planned trajectory (``trajectory_msgs/msg/JointTrajectory``): points, duration, TCP
  path length, the exact minimum clearance (pinocchio + coal against the real boxes), the
  peak joint velocity and acceleration as a fraction of the robot's limits, the reached
  pose against the goal in force when it was sent, and success (collision-free, within the
  limits and, where a goal is known, within the scene's tolerances);
* training curves from ``urplanner_msgs_py/msg/TrainingStatus``;
* per executed MoveToPose goal (its action feedback topic, ``*/_action/feedback``): the
  outcome and the measured final tool error beside the plan's own (the last feedback of
  a goal carries both).

Trajectory topics: those named ``*planned_trajectory`` or ``*episode_trajectory`` if the bag
has any (one message per plan), else every JointTrajectory topic; ``--topic`` overrides (a
topic the bag lacks, or one of another type, is an error naming the bag's topics).
The goal of a trajectory is found from the ``geometry_msgs/msg/PoseStamped`` messages (on
``--goal-topic``, default any). On a topic whose trajectories carry their goal's stamp (the
replanner stamps each plan so; recognised by at least one exact match in the bag) each takes
the goal with exactly its stamp, and one whose goal is missing (sent before the recorder
subscribed) has an unknown goal, noted "goal not in bag". Otherwise a trajectory takes the
latest goal not newer than it, comparing header stamps (the recording time where a stamp is
zero): the planner service's plans (stamp zero) follow their request. Outputs: the table
on stdout, ``trajectories.csv``, ``training.csv``, ``trajectories.png`` and ``training.png``
in ``--out``, and ``executions.csv`` when the bag has action feedback.

Holds under load: a message over ``--max-message-mb`` (8 MiB by default, some 40 000
trajectory points; measuring a trajectory takes about 35 times its size in memory) is not
deserialized but reported, and trajectories wait for the goal matching as their raw bytes,
each deserialized only while it is measured, so memory follows the bag's trajectory bytes
and the largest message, not their sum. Warnings say where ``metadata.yaml`` disagrees with
the storage files (counts, types, topics) and which topics are not read (unknown type, a
planned-trajectory name of another type).
"""

from __future__ import annotations

import argparse
import bisect
import csv
import dataclasses
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from urplanner_core.bags.reader import Recovery, metadata_topics, open_bag
from urplanner_core.bags.types import MOVE_FEEDBACK_MESSAGE, TRAINING_STATUS, deserialize_cdr
from urplanner_core.config_fields import bounded
from urplanner_core.errors import UserError
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning.path import JointPath
from urplanner_core.safe_io import MIB, check_output_dir, size_text
from urplanner_core.scene.scene import Scene, load_scene
from urplanner_core.verify import check_path

JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
STRING = "std_msgs/msg/String"
#: Topic suffix of the pick-and-place rows (``/pick_place/pick_cycle``).
PICK_SUFFIX = "/pick_cycle"
PLAN_SUFFIXES = ("planned_trajectory", "episode_trajectory")
#: Relative excess over a joint limit that still counts as within it.
LIMIT_TOLERANCE = 1e-3
#: The largest message (bytes) the analysis deserializes (``--max-message-mb``).
MAX_MESSAGE_BYTES = 8 * MIB


@dataclass(frozen=True, kw_only=True)
class TrajectoryReport:
    """The measurements of one recorded trajectory (SI units; NaN = not available), built
    by keyword."""

    topic: str
    index: int
    time: float
    points: int
    duration: float
    tcp_length: float
    min_clearance: float
    peak_velocity_ratio: float
    peak_acceleration_ratio: float
    position_error: float
    orientation_error: float
    within_limits: bool
    collision_free: bool
    success: bool
    note: str = ""


@dataclass(frozen=True, kw_only=True)
class ExecutionReport:
    """One MoveToPose goal as its feedback recorded it (SI units).

    Attributes:
        topic: the feedback topic; goal: the goal's index on it (in order of first feedback).
        time: seconds from the bag's start to the goal's last feedback.
        outcome: the last feedback's phase ("succeeded", "aborted", "canceled", "preempted";
            an earlier phase if the recording ended first).
        planned_position_error: the plan's final tool position error (m).
        executed_position_error, executed_orientation_error: measured at the end (m, rad).
        feedback: feedback messages of the goal.
    """

    topic: str
    goal: int
    time: float
    outcome: str
    planned_position_error: float
    executed_position_error: float
    executed_orientation_error: float
    feedback: int


@dataclass(frozen=True)
class BagAnalysis:
    """All of a bag's reports: trajectories, training rows, the topic inventory, and the
    executed action goals.

    ``recovered``: the storage files that had to be recovered (cut short or never closed);
    ``missing``: topic → (messages found, messages its ``metadata.yaml`` lists) where fewer
    were found; ``notes``: the other warnings (metadata that disagrees with the storage,
    topics not read, messages over the size cap).
    """

    trajectories: list[TrajectoryReport]
    training: list[dict[str, object]]
    topics: dict[str, tuple[str, int]]
    start_time: float
    executions: list[ExecutionReport] = field(default_factory=list)
    recovered: tuple[Recovery, ...] = ()
    missing: dict[str, tuple[int, int]] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    #: The pick-and-place segments the ``pick_place`` node reported (its ``~/pick_cycle``
    #: rows: name, kind, code, learned, fallback, fraction, times), in order.
    segments: list[dict[str, object]] = field(default_factory=list)

    def integrity_lines(self) -> list[str]:
        """What was lost or is doubtful, one line each (none for an intact bag)."""
        lines = [r.line() for r in self.recovered]
        for topic, (found, listed) in sorted(self.missing.items()):
            if self.recovered:
                lines.append(
                    f"{topic}: {listed - found} of the {listed} messages metadata.yaml lists "
                    f"are missing (the bag was truncated); {found} analysed"
                )
            else:
                lines.append(
                    f"{topic}: metadata.yaml lists {listed} messages, the storage files hold "
                    f"{found}; the {found} stored are analysed"
                )
        return [*lines, *self.notes]


def _pose_matrix(pose: object) -> np.ndarray:
    p, o = pose.position, pose.orientation
    x, y, z, w = o.x, o.y, o.z, o.w
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def goal_in_base(scene: Scene, msg: object) -> np.ndarray | None:
    """``base_T_goal`` of a PoseStamped in the base frame (empty), or the scene's world frame."""
    frame = msg.header.frame_id
    T = _pose_matrix(msg.pose)
    if frame in ("", scene.robot.base_frame):
        return T
    if frame == scene.frame_id:
        return scene.base_T_world @ T
    return None


def trajectory_arrays(
    scene: Scene, msg: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``times (N,), positions (N, dof)`` and velocities/accelerations if every point has them.

    Columns follow the robot's joint order; raises ``ValueError`` for missing joints.
    """
    names = list(msg.joint_names)
    robot = scene.robot
    missing = [j for j in robot.joint_names if j not in names]
    if missing:
        raise ValueError(f"joints {missing} missing")
    cols = [names.index(j) for j in robot.joint_names]
    pts = msg.points
    for k, p in enumerate(pts):
        if len(p.positions) != len(names):
            raise ValueError(f"point {k} has {len(p.positions)} positions for {len(names)} joints")
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in pts])
    positions = np.array([np.asarray(p.positions, dtype=float)[cols] for p in pts])

    def field(name: str) -> np.ndarray | None:
        rows = [np.asarray(getattr(p, name), dtype=float) for p in pts]
        if all(len(r) == len(names) for r in rows):
            return np.array([r[cols] for r in rows])
        return None

    return times, positions, field("velocities"), field("accelerations")


def analyze_trajectory(
    scene: Scene,
    topic: str,
    index: int,
    time: float,
    msg: object,
    base_T_goal: np.ndarray | None,
) -> TrajectoryReport:
    """Measure one JointTrajectory message (see the module docstring)."""
    nan = float("nan")
    try:
        times, q, qd, qdd = trajectory_arrays(scene, msg)
    except ValueError as exc:
        return TrajectoryReport(
            topic=topic,
            index=index,
            time=time,
            points=len(msg.points),
            duration=nan,
            tcp_length=nan,
            min_clearance=nan,
            peak_velocity_ratio=nan,
            peak_acceleration_ratio=nan,
            position_error=nan,
            orientation_error=nan,
            within_limits=False,
            collision_free=False,
            success=False,
            note=str(exc),
        )
    robot = scene.robot
    n = len(times)
    if n == 0:
        return TrajectoryReport(
            topic=topic,
            index=index,
            time=time,
            points=0,
            duration=0.0,
            tcp_length=0.0,
            min_clearance=nan,
            peak_velocity_ratio=nan,
            peak_acceleration_ratio=nan,
            position_error=nan,
            orientation_error=nan,
            within_limits=True,
            collision_free=True,
            success=False,
            note="empty",
        )
    if n >= 2 and np.all(np.diff(times) > 0):
        fd_v = np.gradient(q, times, axis=0)
        qd = fd_v if qd is None else qd
        qdd = np.gradient(qd, times, axis=0) if qdd is None else qdd
    v_ratio = float(np.max(np.abs(qd) / robot.velocity_limits)) if qd is not None else nan
    a_ratio = float(np.max(np.abs(qdd) / robot.acceleration_limits)) if qdd is not None else nan
    within = bool(
        np.all(robot.within_limits(q))
        and not (v_ratio > 1 + LIMIT_TOLERANCE)
        and not (a_ratio > 1 + LIMIT_TOLERANCE)
    )
    path = JointPath(robot.joint_names, q, planner=topic, planning_time=0.0)
    clearance = float(check_path(scene, q).min_distance)
    pos_err = ori_err = nan
    if base_T_goal is not None:
        tcp = robot.tcp_pose(q[-1])
        pos_err = float(np.linalg.norm(tcp[:3, 3] - base_T_goal[:3, 3]))
        ori_err = float(rotation_angle(tcp[:3, :3], base_T_goal[:3, :3]))
    reached = base_T_goal is None or (
        pos_err <= scene.position_tolerance and ori_err <= scene.orientation_tolerance
    )
    free = clearance > 0.0
    return TrajectoryReport(
        topic=topic,
        index=index,
        time=time,
        points=n,
        duration=float(times[-1]),
        tcp_length=path.tcp_length(scene),
        min_clearance=clearance,
        peak_velocity_ratio=v_ratio,
        peak_acceleration_ratio=a_ratio,
        position_error=pos_err,
        orientation_error=ori_err,
        within_limits=within,
        collision_free=free,
        success=bool(free and within and reached),
        note="" if base_T_goal is not None else "no goal",
    )


def _training_row(msg: object, time: float) -> dict[str, object]:
    return {
        "time": time,
        "run_id": msg.run_id,
        "algorithm": msg.algorithm,
        "scene": msg.scene,
        "episode": int(msg.episode),
        "total_episodes": int(msg.total_episodes),
        "steps": int(msg.steps),
        "reward": float(msg.episode_reward),
        "success": bool(msg.success),
        "rolling_success_rate": float(msg.rolling_success_rate),
        "position_error": float(msg.position_error),
        "orientation_error": float(msg.orientation_error),
        "collisions": int(msg.collisions),
        "critic_loss": float(msg.critic_loss),
        "actor_loss": float(msg.actor_loss),
        "elapsed": float(msg.elapsed),
    }


def _segment_row(text: str, time: float, topic: str, notes: list[str]) -> dict[str, object]:
    """One pick-cycle row (a JSON object); an unreadable one becomes a row saying so."""
    try:
        row = json.loads(text)
    except ValueError:
        row = None
    if not isinstance(row, dict):
        notes.append(f"{topic}: a row that is not a JSON object: {text[:60]!r}")
        return {"name": "?", "kind": "?", "code": "unreadable", "ok": False, "time": time}
    return {**row, "time": time}


def _stamp(msg: object, recorded: int) -> int:
    """Header stamp (ns), or the recording time when the stamp is zero."""
    ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return ns if ns else recorded


def _raw_stamp(raw: bytes, recorded: int) -> int:
    """:func:`_stamp` of a CDR message that starts with a ``std_msgs/Header`` (a
    JointTrajectory), read from its first bytes without deserializing it."""
    if len(raw) < 12:
        return recorded
    order = "little" if raw[1] else "big"  # encapsulation CDR_LE / CDR_BE
    sec = int.from_bytes(raw[4:8], order, signed=True)
    ns = sec * 1_000_000_000 + int.from_bytes(raw[8:12], order)
    return ns if ns else recorded


def _topic_list(inventory: dict[str, tuple[str, int]]) -> str:
    return ", ".join(f"{t} ({m})" for t, (m, _) in sorted(inventory.items())) or "none"


def _check_topics(
    flag: str, asked: list[str], msgtype: str, inventory: dict[str, tuple[str, int]], bag: Path
) -> None:
    """Refuse (:class:`UserError`) a topic ``flag`` names that the bag lacks or that is
    not of ``msgtype``."""
    for topic in asked:
        if topic not in inventory:
            raise UserError(
                f"{flag} {topic}: no such topic in {bag}; its topics: {_topic_list(inventory)}"
            )
        if inventory[topic][0] != msgtype:
            same = [t for t, (m, _) in sorted(inventory.items()) if m == msgtype]
            raise UserError(
                f"{flag} {topic}: its type {inventory[topic][0]} is not {msgtype}; the bag's "
                f"{msgtype} topics: {', '.join(same) or 'none'}"
            )


def _metadata_notes(
    listed: dict[str, tuple[str, int]] | None, inventory: dict[str, tuple[str, int]]
) -> tuple[dict[str, tuple[int, int]], list[str]]:
    """Where ``metadata.yaml`` (``listed``) disagrees with the storage files
    (``inventory``): the topics with fewer messages found than listed, and a note for each
    other disagreement."""
    if listed is None:
        return {}, []
    missing: dict[str, tuple[int, int]] = {}
    notes: list[str] = []
    for topic, (listed_type, count) in sorted(listed.items()):
        found_type, found = inventory.get(topic, (listed_type, 0))
        if found < count:
            missing[topic] = (found, count)
        elif found > count:
            notes.append(
                f"{topic}: metadata.yaml lists {count} messages, the storage files hold "
                f"{found}; the {found} stored are analysed"
            )
        if topic in inventory and found_type != listed_type:
            notes.append(
                f"{topic}: metadata.yaml gives the type {listed_type or '(none)'}, the storage "
                f"files {found_type} (the storage's type is used)"
            )
    for topic, (msgtype, found) in sorted(inventory.items()):
        if topic not in listed:
            notes.append(
                f"{topic}: not listed in metadata.yaml; the storage files hold {found} "
                f"{msgtype} messages"
            )
    return missing, notes


def analyze_bag(
    path: str | Path,
    scene: Scene,
    topics: list[str] | None = None,
    goal_topics: list[str] | None = None,
    max_message_bytes: int = MAX_MESSAGE_BYTES,
) -> BagAnalysis:
    """Read the bag once and measure every trajectory and training status in it; a
    recovered (truncated) bag says so, with the messages lost (:class:`BagAnalysis`).

    ``topics`` / ``goal_topics`` must name topics of the bag of the right type
    (:class:`UserError` lists the bag's topics otherwise). A message over
    ``max_message_bytes`` is not deserialized; :attr:`BagAnalysis.notes` counts it.
    """
    recoveries: list[Recovery] = []
    listed = metadata_topics(Path(path))
    notes: list[str] = []
    oversized: dict[str, list[int]] = {}
    with open_bag(path, recoveries=recoveries) as reader:
        store = reader.typestore
        inventory: dict[str, tuple[str, int]] = {}
        for conn in reader.connections:
            old = inventory.get(conn.topic, (conn.msgtype, 0))
            inventory[conn.topic] = (conn.msgtype, old[1] + conn.msgcount)
        missing, metadata_lines = _metadata_notes(listed, inventory)
        notes += metadata_lines
        _check_topics("--topic", topics or [], JOINT_TRAJECTORY, inventory, Path(path))
        _check_topics("--goal-topic", goal_topics or [], POSE_STAMPED, inventory, Path(path))
        unknown = {t for t, (m, _) in inventory.items() if m not in store.fielddefs}
        for topic in sorted(unknown):
            notes.append(
                f"{topic}: type {inventory[topic][0]} is unknown (defined neither in the bag "
                "nor in ROS 2 Jazzy or URPlanner's interfaces): not read"
            )
        trajectory_topics = [
            t for t, (m, _) in inventory.items() if m == JOINT_TRAJECTORY and t not in unknown
        ]
        if topics:
            chosen = set(topics)
        else:
            planned = [t for t in trajectory_topics if t.endswith(PLAN_SUFFIXES)]
            chosen = set(planned or trajectory_topics)
            for topic, (msgtype, _) in sorted(inventory.items()):
                if topic.endswith(PLAN_SUFFIXES) and msgtype != JOINT_TRAJECTORY:
                    notes.append(
                        f"{topic}: a planned-trajectory topic of type {msgtype}, not "
                        f"{JOINT_TRAJECTORY}: not analysed"
                    )
        wanted = [
            c
            for c in reader.connections
            if c.topic not in unknown
            and (
                c.topic in chosen
                or c.msgtype in (TRAINING_STATUS, MOVE_FEEDBACK_MESSAGE)
                or (c.msgtype == STRING and c.topic.endswith(PICK_SUFFIX))
                or (c.msgtype == POSE_STAMPED and (not goal_topics or c.topic in goal_topics))
            )
        ]
        start = reader.start_time if reader.message_count else 0
        goal_times: list[int] = []
        goals: list[np.ndarray | None] = []
        goal_by_stamp: dict[int, np.ndarray | None] = {}
        # Trajectories wait for the goals as raw CDR bytes (a deserialized one takes ~35x).
        pending: list[tuple[str, int, float, bytes, int]] = []
        counters: dict[str, int] = {}
        training: list[dict[str, object]] = []
        segments: list[dict[str, object]] = []
        executions: dict[tuple[str, bytes], ExecutionReport] = {}
        for conn, stamp, raw in reader.messages(connections=wanted):
            t = (stamp - start) * 1e-9
            trajectory = conn.topic in chosen
            if trajectory:
                index = counters.get(conn.topic, 0)
                counters[conn.topic] = index + 1
            if len(raw) > max_message_bytes:
                oversized.setdefault(conn.topic, []).append(len(raw))
                continue
            if trajectory:
                pending.append((conn.topic, index, t, bytes(raw), _raw_stamp(raw, stamp)))
                continue
            msg = deserialize_cdr(store, conn.msgtype, raw)
            if conn.msgtype == POSE_STAMPED:
                at = bisect.bisect_right(goal_times, _stamp(msg, stamp))
                goal_times.insert(at, _stamp(msg, stamp))
                goals.insert(at, goal_in_base(scene, msg))
                goal_by_stamp[_stamp(msg, stamp)] = goals[at]
            elif conn.msgtype == TRAINING_STATUS:
                training.append(_training_row(msg, t))
            elif conn.msgtype == STRING:
                segments.append(_segment_row(msg.data, t, conn.topic, notes))
            elif conn.msgtype == MOVE_FEEDBACK_MESSAGE:
                key = (conn.topic, bytes(msg.goal_id.uuid))
                previous = executions.get(key)
                goal = sum(k[0] == conn.topic for k in executions) if previous is None else 0
                fb = msg.feedback
                executions[key] = ExecutionReport(
                    topic=conn.topic,
                    goal=goal if previous is None else previous.goal,
                    time=t,
                    outcome=fb.phase,
                    planned_position_error=fb.planned_position_error,
                    executed_position_error=fb.position_distance,
                    executed_orientation_error=fb.orientation_distance,
                    feedback=1 if previous is None else previous.feedback + 1,
                )
    for topic, sizes in sorted(oversized.items()):
        notes.append(
            f"{topic}: {len(sizes)} message(s) not analysed: {size_text(max(sizes))} (the "
            f"largest) is over the {size_text(max_message_bytes)} cap on one message "
            "(--max-message-mb raises it)"
        )
    # Topics following the goal-stamp convention: some trajectory's stamp is a goal's.
    exact = {topic for topic, _, _, _, key in pending if key in goal_by_stamp}
    reports: list[TrajectoryReport] = []
    pending.reverse()
    while pending:  # popped, so a measured trajectory's bytes are freed
        topic, index, t, raw, key = pending.pop()
        note = ""
        if topic in exact:
            goal = goal_by_stamp.get(key)
            note = "" if key in goal_by_stamp else "goal not in bag"
        else:
            at = bisect.bisect_right(goal_times, key)
            goal = goals[at - 1] if at else None
        msg = deserialize_cdr(store, JOINT_TRAJECTORY, raw)
        del raw
        report = analyze_trajectory(scene, topic, index, t, msg, goal)
        reports.append(dataclasses.replace(report, note=note) if note else report)
    return BagAnalysis(
        reports,
        training,
        inventory,
        start * 1e-9,
        list(executions.values()),
        tuple(recoveries),
        missing,
        tuple(notes),
        segments,
    )


# -- output --------------------------------------------------------------------------------
def _fmt(value: float, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value * scale:.{digits}f}"


def format_table(analysis: BagAnalysis) -> str:
    """The per-trajectory table and the training summary as text."""
    lines = []
    head = (
        f"{'#':>3} {'topic':<36} {'t_s':>7} {'pts':>5} {'dur_s':>6} {'tcp_m':>6} "
        f"{'clear_cm':>8} {'v/vmax':>6} {'a/amax':>6} {'pos_cm':>6} {'ori_deg':>7} ok"
    )
    lines.append(head)
    for i, r in enumerate(analysis.trajectories):
        topic = r.topic if len(r.topic) <= 36 else "…" + r.topic[-35:]
        lines.append(
            f"{i:>3} {topic:<36} {r.time:>7.2f} {r.points:>5} {_fmt(r.duration):>6} "
            f"{_fmt(r.tcp_length):>6} {_fmt(r.min_clearance, 100):>8} "
            f"{_fmt(r.peak_velocity_ratio):>6} {_fmt(r.peak_acceleration_ratio):>6} "
            f"{_fmt(r.position_error, 100):>6} {_fmt(r.orientation_error, 180 / math.pi, 1):>7} "
            f"{'yes' if r.success else 'no'}{'  ' + r.note if r.note else ''}"
        )
    for topic in dict.fromkeys(r.topic for r in analysis.trajectories):
        rs = [r for r in analysis.trajectories if r.topic == topic]
        lines.append(
            f"{topic}: {len(rs)} trajectories, {sum(r.success for r in rs)} successful, "
            f"min clearance {_fmt(min(r.min_clearance for r in rs), 100)} cm, peak v/vmax "
            f"{_fmt(max(r.peak_velocity_ratio for r in rs))}, a/amax "
            f"{_fmt(max(r.peak_acceleration_ratio for r in rs))}"
        )
    n = len(analysis.trajectories)
    ok = sum(r.success for r in analysis.trajectories)
    lines.append(f"trajectories: {n}, successful: {ok}")
    lines += _execution_lines(analysis.executions)
    lines += _segment_lines(analysis.segments)
    if analysis.training:
        last = analysis.training[-1]
        lines.append(
            f"training: {len(analysis.training)} status messages, run {last['run_id']} "
            f"({last['algorithm']} on {last['scene']}), episode {last['episode'] + 1}/"
            f"{last['total_episodes']}, rolling success {last['rolling_success_rate']:.2f}"
        )
    return "\n".join(lines)


def _segment_lines(segments: list[dict[str, object]]) -> list[str]:
    """The pick cycle: one row per segment, then how many passed."""
    if not segments:
        return []
    lines = [f"{'segment':<10} {'kind':<9} {'code':<16} {'by':<22} {'plan_ms':>7} "
             f"{'fraction':>8} {'exec':<9} ok"]  # fmt: skip
    for row in segments:
        fraction = row.get("fraction")
        by = str(row.get("policy", "")) + (" (fallback)" if row.get("fallback") else "")
        plan_ms = row.get("planning_time")
        lines.append(
            f"{str(row.get('name', '?')):<10} {str(row.get('kind', '?')):<9} "
            f"{str(row.get('code', '?')):<16} {by[:22]:<22} "
            f"{_fmt(plan_ms if isinstance(plan_ms, float | int) else math.nan, 1e3, 0):>7} "
            f"{_fmt(fraction if isinstance(fraction, float | int) else math.nan):>8} "
            f"{str(row.get('outcome', '')):<9} {'yes' if row.get('ok') else 'no'}"
        )
    ok = sum(bool(r.get("ok")) for r in segments)
    learned = [r for r in segments if r.get("learned")]
    fallback = sum(bool(r.get("fallback")) for r in learned)
    lines.append(
        f"pick cycle: {len(segments)} segments, {ok} ok; {len(learned)} learned segments, "
        f"{fallback} answered by the fallback"
    )
    return lines


def _execution_lines(executions: list[ExecutionReport]) -> list[str]:
    """The executed goals: one row each, then outcome counts and executed vs planned error."""
    if not executions:
        return []
    lines = [f"{'goal':>4} {'outcome':<10} {'t_s':>7} {'planned_mm':>10} {'executed_mm':>11} fb"]
    for e in executions:
        lines.append(
            f"{e.goal:>4} {e.outcome:<10} {e.time:>7.2f} "
            f"{_fmt(e.planned_position_error, 1e3):>10} "
            f"{_fmt(e.executed_position_error, 1e3):>11} {e.feedback}"
        )
    counts: dict[str, int] = {}
    for e in executions:
        counts[e.outcome] = counts.get(e.outcome, 0) + 1
    done = [e for e in executions if e.outcome == "succeeded"]
    text = ", ".join(f"{n} {outcome}" for outcome, n in counts.items())
    line = f"executions: {len(executions)} goals ({text})"
    if done:
        gap = [e.executed_position_error - e.planned_position_error for e in done]
        line += (
            f"; succeeded: executed final error mean "
            f"{_fmt(float(np.mean([e.executed_position_error for e in done])), 1e3)} mm vs "
            f"planned {_fmt(float(np.mean([e.planned_position_error for e in done])), 1e3)} mm "
            f"(largest excess {_fmt(max(gap), 1e3)} mm)"
        )
    return [*lines, line]


def write_csv(rows: list[dict[str, object]], path: Path) -> Path:
    """Write dict rows (same keys) as CSV; an empty list writes an empty file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    return path


def plot_trajectories(scene: Scene, analysis: BagAnalysis, bag: str | Path, out: Path) -> Path:
    """Clearance and peak v/a ratios per trajectory, and their TCP paths (top view)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    from urplanner_core.evaluation.plots import box_outlines

    reports = analysis.trajectories
    fig = Figure(figsize=(12, 8))
    FigureCanvasAgg(fig)
    (ax_xy, ax_xz), (ax_c, ax_r) = fig.subplots(2, 2)
    for ax, axes, view in ((ax_xy, (0, 1), "top (x-y)"), (ax_xz, (0, 2), "side (x-z)")):
        for outline in box_outlines(scene, axes):
            ax.add_patch(Polygon(outline, closed=True, fc="0.6", ec="0.3", lw=0.8, alpha=0.35))
        ax.set_title(f"TCP paths, {view}, world frame")
        ax.set_aspect("equal", adjustable="datalim")
    wanted = {(r.topic, r.index) for r in reports if math.isfinite(r.duration)}
    world_T_base = scene.world_T_base
    counters: dict[str, int] = {}
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic in {r.topic for r in reports}]
        for conn, _, raw in reader.messages(connections=conns):
            index = counters.get(conn.topic, 0)
            counters[conn.topic] = index + 1
            if (conn.topic, index) not in wanted:
                continue
            msg = deserialize_cdr(reader.typestore, conn.msgtype, raw)
            _, q, _, _ = trajectory_arrays(scene, msg)
            path = JointPath(scene.robot.joint_names, q, planner=conn.topic, planning_time=0.0)
            tcp = path.tcp_path(scene) @ world_T_base[:3, :3].T + world_T_base[:3, 3]
            ax_xy.plot(tcp[:, 0], tcp[:, 1], lw=0.8)
            ax_xz.plot(tcp[:, 0], tcp[:, 2], lw=0.8)
    idx = np.arange(len(reports))
    ax_c.bar(
        idx,
        [100 * r.min_clearance for r in reports],
        color=["tab:green" if r.success else "tab:red" for r in reports],
    )
    ax_c.set_xlabel("trajectory")
    ax_c.set_ylabel("min clearance (cm)")
    ax_c.set_title("exact minimum clearance (green: success)")
    ax_r.plot(idx, [r.peak_velocity_ratio for r in reports], "o-", label="peak |v| / v_max")
    ax_r.plot(idx, [r.peak_acceleration_ratio for r in reports], "s-", label="peak |a| / a_max")
    ax_r.axhline(1.0, color="k", lw=0.8, ls="--")
    ax_r.set_xlabel("trajectory")
    ax_r.set_title("peak joint velocity / acceleration vs limits")
    ax_r.legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out


def plot_training_curves(rows: list[dict[str, object]], out: Path) -> Path:
    """Episode reward and rolling success rate per run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    ax_r, ax_s = fig.subplots(1, 2)
    for run in dict.fromkeys(r["run_id"] for r in rows):
        sel = [r for r in rows if r["run_id"] == run]
        ep = [r["episode"] for r in sel]
        ax_r.plot(ep, [r["reward"] for r in sel], lw=0.8, label=str(run))
        ax_s.plot(ep, [r["rolling_success_rate"] for r in sel], lw=1.0, label=str(run))
    ax_r.set_xlabel("episode")
    ax_r.set_ylabel("episode reward")
    ax_s.set_xlabel("episode")
    ax_s.set_ylabel("rolling success rate")
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out


def write_outputs(
    scene: Scene, analysis: BagAnalysis, bag: str | Path, out: Path
) -> dict[str, Path]:
    """CSV files and PNG plots of an analysis; returns name → path of what was written."""
    paths = {
        "trajectories.csv": write_csv(
            [asdict(r) for r in analysis.trajectories], out / "trajectories.csv"
        )
    }
    if analysis.trajectories:
        paths["trajectories.png"] = plot_trajectories(
            scene, analysis, bag, out / "trajectories.png"
        )
    if analysis.executions:
        paths["executions.csv"] = write_csv(
            [asdict(e) for e in analysis.executions], out / "executions.csv"
        )
    if analysis.training:
        paths["training.csv"] = write_csv(analysis.training, out / "training.csv")
        paths["training.png"] = plot_training_curves(analysis.training, out / "training.png")
    return paths


def default_out(bag: Path) -> Path:
    """``<bag>_analysis`` next to the bag (directory or file)."""
    bag = bag.resolve()
    return bag.with_name(f"{bag.stem if bag.is_file() else bag.name}_analysis")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bag analyze``."""
    bag = sub.add_parser("bag", help="rosbag2 MCAP bags: analysis of recorded runs")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True)
    parser = bag_sub.add_parser(
        "analyze", help="per-trajectory metrics and training curves of a rosbag2 MCAP bag"
    )
    parser.add_argument("path", type=Path, help="bag directory or .mcap file")
    parser.add_argument("--scene", default="default", help="scene name or YAML path")
    parser.add_argument(
        "--topic", action="append", default=[], help="JointTrajectory topic (repeatable)"
    )
    parser.add_argument(
        "--goal-topic", action="append", default=[], help="PoseStamped goal topic (repeatable)"
    )
    parser.add_argument("--out", type=Path, help="output folder (default: <bag>_analysis)")
    parser.add_argument(
        "--max-message-mb",
        type=bounded(int, 1, 4096),
        default=MAX_MESSAGE_BYTES // MIB,
        help="largest message analysed (MiB; measuring a trajectory takes about 35 times its "
        "size in memory); larger ones are reported, not read",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Analyse, print the table and the output paths."""
    out = args.out if args.out is not None else default_out(args.path)
    check_output_dir(out, "analysis folder")  # before the analysis, not after it
    scene = load_scene(args.scene)
    analysis = analyze_bag(
        args.path,
        scene,
        args.topic or None,
        args.goal_topic or None,
        args.max_message_mb * MIB,
    )
    print(
        f"bag {args.path}: "
        + ", ".join(
            f"{t} ({m.rsplit('/', 1)[-1]}, {n})" for t, (m, n) in sorted(analysis.topics.items())
        )
    )
    for line in analysis.integrity_lines():
        print(f"warning: {line}")
    print(format_table(analysis))
    for name, path in write_outputs(scene, analysis, args.path, out).items():
        print(f"{name}: {path}")
    return 0
