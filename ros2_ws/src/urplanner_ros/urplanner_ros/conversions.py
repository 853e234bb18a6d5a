"""Messages ↔ urplanner_core values: the one module where ROS types meet the core.

Functions are pure (no node, no I/O) and raise :class:`ConversionError` with the MoveIt
error code the service answers for a malformed message.
"""

from __future__ import annotations

import array
import math
from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, Pose, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from urplanner_core.geometry.boxes import Boxes
from urplanner_core.planning import errors
from urplanner_core.planning.timing import TimedTrajectory
from urplanner_core.scene.scene import Scene

#: Largest accepted deviation of a goal quaternion's norm from 1.
QUATERNION_NORM_TOLERANCE = 1e-3


class ConversionError(ValueError):
    """A message cannot be converted; ``code`` is the MoveIt error code to answer."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def quat_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """``(3, 3)`` rotation of a unit quaternion (x, y, z, w)."""
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rot: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix ``(3, 3)``."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return float(x), float(y), float(z), float(w)


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """``(4, 4)`` of a pose with a unit quaternion; :class:`ConversionError` otherwise."""
    p, o = pose.position, pose.orientation
    values = [p.x, p.y, p.z, o.x, o.y, o.z, o.w]
    if not all(math.isfinite(v) for v in values):
        raise ConversionError(errors.INVALID_GOAL_CONSTRAINTS, "goal pose has NaN or inf entries")
    norm = math.sqrt(o.x**2 + o.y**2 + o.z**2 + o.w**2)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ConversionError(
            errors.INVALID_GOAL_CONSTRAINTS,
            f"goal orientation quaternion has norm {norm:.4f}, not 1",
        )
    out = np.eye(4)
    out[:3, :3] = quat_to_matrix(o.x / norm, o.y / norm, o.z / norm, o.w / norm)
    out[:3, 3] = [p.x, p.y, p.z]
    return out


def parse_static_transforms(entries: Sequence[str]) -> dict[str, np.ndarray]:
    """``"FRAME x y z qx qy qz qw"`` entries (FRAME's pose in the base frame) → base_T_frame.

    Raises ``ValueError`` naming the entry for a malformed one.
    """
    out: dict[str, np.ndarray] = {}
    for entry in entries:
        fields = entry.split()
        if len(fields) != 8:
            raise ValueError(f"static transform '{entry}': need 'FRAME x y z qx qy qz qw'")
        try:
            pose = Pose()
            pose.position = Point(x=float(fields[1]), y=float(fields[2]), z=float(fields[3]))
            q = [float(v) for v in fields[4:]]
            pose.orientation.x, pose.orientation.y, pose.orientation.z = q[:3]
            pose.orientation.w = q[3]
            out[fields[0]] = pose_to_matrix(pose)
        except (ValueError, ConversionError) as exc:
            raise ValueError(f"static transform '{entry}': {exc}") from None
    return out


def goal_to_base(
    msg: PoseStamped, base_frame: str, frames: Mapping[str, np.ndarray]
) -> np.ndarray:
    """``base_T_goal (4, 4)`` of a goal; ``frames`` maps known frames to ``base_T_frame``.

    An empty ``header.frame_id`` means the base frame; any frame outside ``frames`` is a
    FRAME_TRANSFORM_FAILURE (:class:`urplanner_ros.frames.FrameResolver` asks tf2 first
    where it is installed).
    """
    frame = msg.header.frame_id or base_frame
    frame_goal = pose_to_matrix(msg.pose)
    if frame == base_frame:
        return frame_goal
    if frame not in frames:
        known = ", ".join(sorted({base_frame, *frames}))
        raise ConversionError(
            errors.FRAME_TRANSFORM_FAILURE,
            f"no transform from goal frame '{frame}' to base frame '{base_frame}' "
            f"(known: {known})",
        )
    return frames[frame] @ frame_goal


def parse_joint_name_map(entries: Sequence[str]) -> dict[str, str]:
    """``"external:internal"`` entries → {external name: robot joint name}."""
    out = {}
    for entry in entries:
        external, sep, internal = entry.partition(":")
        if not sep or not external or not internal:
            raise ValueError(f"joint name mapping '{entry}': need 'external:internal'")
        out[external.strip()] = internal.strip()
    return out


def joint_state_to_q(
    msg: JointState,
    joint_names: Sequence[str],
    name_map: Mapping[str, str] | None = None,
    ignored: Sequence[str] = (),
    what: str = "start state",
    code: int = errors.INVALID_ROBOT_STATE,
) -> np.ndarray:
    """``q (dof,)`` in the robot's joint order from a JointState matched by name.

    Names pass through ``name_map`` first; names in ``ignored`` (e.g. gripper fingers the
    robot model locks) are skipped. Unknown, duplicate or missing names, or a position list
    of another length, are ``code`` (INVALID_ROBOT_STATE), the message naming ``what``.
    """
    name_map = name_map or {}
    names = [name_map.get(n, n) for n in msg.name]
    positions = list(msg.position)
    if len(positions) != len(names):
        raise ConversionError(
            code,
            f"{what} has {len(names)} names but {len(positions)} positions",
        )
    index = {n: i for i, n in enumerate(joint_names)}
    q = np.full(len(joint_names), np.nan)
    for name, value in zip(names, positions, strict=True):
        if name in ignored:
            continue
        if name not in index:
            raise ConversionError(
                code,
                f"{what} names unknown joint '{name}' (robot joints: "
                f"{', '.join(joint_names)})",
            )
        if not math.isnan(q[index[name]]):
            raise ConversionError(code, f"{what}: joint '{name}' given twice")
        if not math.isfinite(value):
            raise ConversionError(code, f"{what}: joint '{name}' is {value}")
        q[index[name]] = value
    missing = [n for n in joint_names if math.isnan(q[index[n]])]
    if missing:
        raise ConversionError(
            code, f"{what} lacks joints {', '.join(missing)}"
        )
    return q


def to_duration(seconds: float) -> Duration:
    """builtin_interfaces/Duration of a non-negative time (s), nanoseconds rounded."""
    total = int(round(seconds * 1e9))
    return Duration(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def from_duration(d: Duration) -> float:
    """Seconds of a builtin_interfaces/Duration."""
    return d.sec + d.nanosec * 1e-9


def trajectory_to_msg(
    trajectory: TimedTrajectory, frame_id: str, joint_names: Sequence[str] | None = None
) -> JointTrajectory:
    """JointTrajectory with positions, velocities, accelerations and time_from_start.

    ``joint_names`` renames the joints (e.g. back to the controller's names); the stamp
    stays zero, which joint_trajectory_controller reads as "start now".
    """
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = list(joint_names or trajectory.joint_names)
    msg.points = trajectory_points(
        trajectory.times, trajectory.positions, trajectory.velocities, trajectory.accelerations
    )
    return msg


def _doubles(row: np.ndarray) -> array.array:
    """``row`` as the ``array('d')`` a ``sequence<double>`` field holds: assigned as is by
    the message's setter (a list is checked value by value and copied into one) and copied
    as one block by the serializer."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(row, dtype=np.float64).tobytes())
    return out


def _rows(values: np.ndarray) -> list[array.array]:
    """The rows of ``values (N, dof)`` as ``array('d')``: one copy into one block, then one
    slice per row (a slice of an array is a new array)."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    flat = _doubles(values.reshape(-1))
    dof = values.shape[1]
    return [flat[i * dof : (i + 1) * dof] for i in range(len(values))]


def _fills_slots(cls: type, fields: Sequence[str]) -> bool:
    """Whether ``cls`` is a rosidl-generated message class holding exactly ``fields`` in
    the slots ``_<field>`` plus ``_check_fields`` (the layout of Jazzy's generated Python)."""
    slots = set(getattr(cls, "__slots__", ()))
    return slots == {f"_{f}" for f in fields} | {"_check_fields"} and set(
        cls.get_fields_and_field_types()
    ) == set(fields)


_POINT_FIELDS = ("positions", "velocities", "accelerations", "effort", "time_from_start")
#: Whether :func:`trajectory_points` fills the messages' slots itself. A generated
#: constructor checks its keyword names, copies every array it is given, makes a default
#: ``Duration`` even when one is passed, and per point costs ~10x the slot assignments;
#: a message class of another layout is built by its constructor.
DIRECT_POINTS = _fills_slots(JointTrajectoryPoint, _POINT_FIELDS) and _fills_slots(
    Duration, ("sec", "nanosec")
)
#: The ``check_fields`` setting the generated constructors give a message
#: (``ROS_PYTHON_CHECK_FIELDS``), kept by the points built directly.
_CHECK_FIELDS = bool(getattr(JointTrajectoryPoint(), "_check_fields", False))


def _direct_point(
    positions: array.array,
    velocities: array.array,
    accelerations: array.array,
    sec: int,
    nanosec: int,
) -> JointTrajectoryPoint:
    """The JointTrajectoryPoint its constructor makes of these values, by slot assignment
    (:data:`DIRECT_POINTS`); the arrays are used as they are, not copied."""
    stamp = Duration.__new__(Duration)
    stamp._check_fields = _CHECK_FIELDS
    stamp._sec, stamp._nanosec = sec, nanosec
    point = JointTrajectoryPoint.__new__(JointTrajectoryPoint)
    point._check_fields = _CHECK_FIELDS
    point._positions, point._velocities, point._accelerations = (
        positions, velocities, accelerations
    )  # fmt: skip
    point._effort = array.array("d")
    point._time_from_start = stamp
    return point


#: Whether :func:`points_msgs` fills the Points' slots itself (as :data:`DIRECT_POINTS`).
DIRECT_XYZ = _fills_slots(Point, ("x", "y", "z"))


def points_msgs(xyz: np.ndarray) -> list[Point]:
    """geometry_msgs/Points of ``xyz (N, 3)``: the messages ``Point(x=, y=, z=)`` makes,
    built directly where :data:`DIRECT_XYZ` (a marker's line strip holds hundreds)."""
    rows = np.asarray(xyz, dtype=float).reshape(-1, 3).tolist()
    if not DIRECT_XYZ:
        return [Point(x=x, y=y, z=z) for x, y, z in rows]
    out = []
    new = Point.__new__
    for x, y, z in rows:
        point = new(Point)
        point._check_fields = _CHECK_FIELDS
        point._x, point._y, point._z = x, y, z
        out.append(point)
    return out


def trajectory_points(
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray | None = None,
) -> list[JointTrajectoryPoint]:
    """JointTrajectoryPoints of ``times (N,)`` and ``(N, dof)`` arrays (the same messages
    as their constructor makes, built directly where :data:`DIRECT_POINTS`)."""
    nanos = np.round(np.asarray(times, dtype=float) * 1e9).astype(np.int64).tolist()
    q_rows, v_rows = _rows(positions), _rows(velocities)
    if len(q_rows) != len(nanos) or len(v_rows) != len(nanos):
        raise ValueError(
            f"trajectory_points: {len(nanos)} times, {len(q_rows)} positions, "
            f"{len(v_rows)} velocities"
        )
    a_rows = None if accelerations is None else _rows(accelerations)
    if a_rows is not None and len(a_rows) != len(nanos):
        raise ValueError(f"trajectory_points: {len(nanos)} times, {len(a_rows)} accelerations")
    points = []
    for i, total in enumerate(nanos):
        sec, nanosec = divmod(total, 1_000_000_000)
        accel = array.array("d") if a_rows is None else a_rows[i]
        if DIRECT_POINTS:
            points.append(_direct_point(q_rows[i], v_rows[i], accel, sec, nanosec))
            continue
        points.append(
            JointTrajectoryPoint(
                positions=q_rows[i],
                velocities=v_rows[i],
                accelerations=accel,
                time_from_start=Duration(sec=sec, nanosec=nanosec),
            )
        )
    return points


def _color(r: float, g: float, b: float, a: float) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _box_markers(boxes: Boxes, frame_id: str, ns: str, color: ColorRGBA) -> list[Marker]:
    out = []
    for i, (base_T_box, half) in enumerate(
        zip(boxes.world_T_box, boxes.half_extents, strict=True)
    ):
        m = Marker(ns=ns, id=i, type=Marker.CUBE, action=Marker.ADD, color=color)
        m.header.frame_id = frame_id
        m.pose = matrix_to_pose(base_T_box)
        m.scale.x, m.scale.y, m.scale.z = (2.0 * half).tolist()
        out.append(m)
    return out


def matrix_to_pose(base_T: np.ndarray) -> Pose:
    """Pose of a ``(4, 4)`` transform."""
    pose = Pose()
    pose.position = Point(x=float(base_T[0, 3]), y=float(base_T[1, 3]), z=float(base_T[2, 3]))
    x, y, z, w = matrix_to_quat(base_T[:3, :3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = x, y, z, w
    return pose


def scene_markers(
    scene: Scene,
    frame_id: str,
    tcp_path: np.ndarray | None = None,
    base_T_goal: np.ndarray | None = None,
) -> MarkerArray:
    """Obstacles (real boxes), the target region, and optionally a TCP path and a goal.

    Everything in the base frame ``frame_id``; ``tcp_path`` is ``(N, 3)``.
    """
    base_boxes = scene.obstacles.transformed(scene.base_T_world)
    markers = _box_markers(base_boxes, frame_id, "obstacles", _color(0.6, 0.6, 0.65, 0.8))
    region = scene.target_region
    target = Marker(ns="target_region", id=0, type=Marker.CUBE, action=Marker.ADD)
    target.header.frame_id = frame_id
    base_T_region = scene.goal_in_base(region.center, np.eye(3))
    target.pose = matrix_to_pose(base_T_region)
    target.scale.x, target.scale.y = float(region.size[0]), float(region.size[1])
    target.scale.z = max(float(region.size[2]), 0.002)
    target.color = _color(0.2, 0.8, 0.2, 0.3)
    markers.append(target)
    markers += held_markers(scene)
    markers += plan_markers(frame_id, tcp_path, base_T_goal)
    return MarkerArray(markers=markers)


def held_markers(scene: Scene) -> list[Marker]:
    """The objects the robot holds, as cubes locked to their frame (the TCP): RViz moves
    them with the hand through TF, as MoveIt shows attached collision objects. The first
    marker clears the namespace, so a detached object's cube goes away."""
    clear = Marker(ns="attached", id=0, action=Marker.DELETEALL)
    markers = [clear]
    for k, obj in enumerate(scene.robot.attached):
        cube = Marker(ns="attached", id=k, type=Marker.CUBE, action=Marker.ADD)
        cube.header.frame_id = obj.frame
        cube.frame_locked = True
        cube.pose = matrix_to_pose(obj.frame_T_box)
        cube.scale.x, cube.scale.y, cube.scale.z = (2.0 * obj.half_extents).tolist()
        cube.color = _color(0.9, 0.6, 0.1, 0.9)
        cube.text = obj.name
        markers.append(cube)
    return markers


def plan_markers(
    frame_id: str, tcp_path: np.ndarray | None = None, base_T_goal: np.ndarray | None = None
) -> list[Marker]:
    """A plan's markers: its TCP path ``(N, 3)`` as a line strip and the goal as an arrow."""
    markers = []
    if tcp_path is not None and len(tcp_path):
        line = Marker(ns="tcp_path", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        line.header.frame_id = frame_id
        line.pose.orientation.w = 1.0
        line.scale.x = 0.005
        line.color = _color(0.1, 0.4, 1.0, 1.0)
        line.points = points_msgs(tcp_path)
        markers.append(line)
    if base_T_goal is not None:
        goal = Marker(ns="goal", id=0, type=Marker.ARROW, action=Marker.ADD)
        goal.header.frame_id = frame_id
        # The arrow points along the goal's tool z axis (the approach direction).
        pose = base_T_goal.copy()
        pose[:3, :3] = base_T_goal[:3, :3] @ np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0.0]])
        goal.pose = matrix_to_pose(pose)
        goal.scale.x, goal.scale.y, goal.scale.z = 0.08, 0.01, 0.01
        goal.color = _color(1.0, 0.3, 0.1, 1.0)
        markers.append(goal)
    return markers
