"""Robot model: joints, limits, the parameterized line-segment model and batched FK.

A :class:`RobotModel` is immutable. It is built from a robot spec (``models/robots/<name>/
robot.yaml``: URDF + segments + radius + TCP + acceleration limits), from a bare URDF
(``robot_description``; segments are then derived from the joint origins, Sec. III-A), or
from a DH table (the paper's form).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from urplanner_core.robot.chain import (
    DHRow,
    KinematicChain,
    chain_from_dh,
    chain_from_pinocchio,
    frame_poses,
    joint_frames,
    joint_poses,
)
from urplanner_core.safe_io import TEXT_LIMIT, InputFileError, read_text_bounded
from urplanner_core.yaml_input import YamlInputError, read_yaml

#: Acceleration limit used when a URDF carries none and no spec gives one (rad/s^2).
#: URDF has no acceleration field; 5 rad/s^2 is a conservative value for 7-DoF
#: collaborative arms (Panda's datasheet: 7.5–20 rad/s^2, iiwa: not published).
DEFAULT_ACCELERATION_LIMIT = 5.0
#: Encapsulating-cylinder radius a_r used for a bare URDF without a spec (m).
DEFAULT_LINK_RADIUS = 0.06


class RobotModelError(ValueError):
    """A robot spec, URDF or DH table is malformed; the message names the source and key."""


@dataclass(frozen=True)
class SegmentSpec:
    """A link segment between two points rigidly attached to chain frames, with its capsule
    radius (``None``: the robot's :attr:`RobotModel.link_radius`)."""

    from_frame: str
    from_xyz: tuple[float, float, float]
    to_frame: str
    to_xyz: tuple[float, float, float]
    radius: float | None = None
    #: Name of the attached object this segment encloses ("" for the arm's own links).
    attached: str = ""


@dataclass(frozen=True, eq=False)
class AttachedObject:
    """A box held by the robot (MoveIt's ``AttachedCollisionObject``): rigid in ``frame``.

    Attributes:
        name: the obstacle's name (it leaves the scene's obstacles while attached).
        frame: the chain frame it is fixed in (the TCP frame).
        frame_T_box: ``(4, 4)`` its pose in ``frame``.
        half_extents: ``(3,)`` half sizes (m).
    """

    name: str
    frame: str
    frame_T_box: np.ndarray
    half_extents: np.ndarray


@dataclass(frozen=True, eq=False)
class RobotModel:
    """An immutable manipulator description.

    Attributes:
        name: robot name (spec name or URDF ``<robot name>``).
        joint_names: ``(dof,)`` actuated joints, in the order of every ``q``.
        lower, upper: ``(dof,)`` position limits (rad).
        velocity_limits: ``(dof,)`` (rad/s), from the URDF.
        acceleration_limits: ``(dof,)`` (rad/s^2), from the spec (URDF has none).
        base_frame: the frame all poses are expressed in.
        tcp_frame: the tool centre point frame.
        link_radius: a_r, radius of the cylinders encapsulating the segments (m); with
            per-segment radii (:attr:`SegmentSpec.radius`), the radius of the segments that
            give none (:attr:`segment_radii` has every segment's, :attr:`max_radius` the
            largest).
        segments: the consolidated link segments (Sec. III-A).
        chain: batched-FK description holding the segment frames and the TCP frame.
        urdf_path: the URDF file (``None`` for a DH model or a URDF given as a string).
        urdf_xml: the URDF text (``None`` for a DH model).
        package_dirs: where ``package://`` mesh URIs resolve.
        locked_joints: non-actuated joints (e.g. fingers) and the value they are locked at.
        collision: ``"meshes"`` (URDF collision geometry) or ``"capsules"`` (segments).
        attached: held objects (:mod:`urplanner_core.scene.attached`): each is a box for
            the exact check and capsules (segments marked with its name) for the
            parameterized space.
    """

    name: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray
    acceleration_limits: np.ndarray
    base_frame: str
    tcp_frame: str
    link_radius: float
    segments: tuple[SegmentSpec, ...]
    chain: KinematicChain
    urdf_path: Path | None = None
    urdf_xml: str | None = None
    package_dirs: tuple[Path, ...] = ()
    locked_joints: Mapping[str, float] = field(default_factory=dict)
    collision: str = "capsules"
    #: Objects the robot holds; their enclosing segments are the last of :attr:`segments`.
    attached: tuple[AttachedObject, ...] = ()
    _seg_joint: np.ndarray = field(init=False, repr=False)
    _seg_local: np.ndarray = field(init=False, repr=False)
    _seg_radius: np.ndarray = field(init=False, repr=False)
    _tcp_index: int = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for arr in (self.lower, self.upper, self.velocity_limits, self.acceleration_limits):
            if arr.shape != (self.dof,):
                raise RobotModelError(f"robot '{self.name}': limit arrays must have {self.dof}")
            arr.setflags(write=False)
        if not (math.isfinite(self.link_radius) and self.link_radius > 0):
            raise RobotModelError(f"robot '{self.name}': link_radius must be > 0")
        radii = np.array(
            [self.link_radius if s.radius is None else float(s.radius) for s in self.segments]
        )
        bad = np.flatnonzero(~np.isfinite(radii) | (radii <= 0))
        if bad.size:
            raise RobotModelError(
                f"robot '{self.name}': segments[{int(bad[0])}].radius must be > 0, got "
                f"{radii[bad[0]]}"
            )
        radii.setflags(write=False)
        object.__setattr__(self, "_seg_radius", radii)
        frames = []
        points = []
        for seg in self.segments:
            for frame, xyz in ((seg.from_frame, seg.from_xyz), (seg.to_frame, seg.to_xyz)):
                frames.append(self.chain.frame_index(frame))
                points.append((*xyz, 1.0))
        # Segment end points are constant in their joint's frame: p_joint = joint_T_frame @ p.
        frames_arr = np.array(frames, dtype=int)
        local = np.einsum(
            "kij,kj->ki", self.chain.joint_T_frame[frames_arr], np.array(points).reshape(-1, 4)
        )[:, :3]
        seg_joint = self.chain.frame_joint[frames_arr] + 1
        seg_joint.setflags(write=False)
        local.setflags(write=False)
        object.__setattr__(self, "_seg_joint", seg_joint)
        object.__setattr__(self, "_seg_local", local)
        object.__setattr__(self, "_tcp_index", self.chain.frame_index(self.tcp_frame))

    @property
    def dof(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def n_segments(self) -> int:
        """Number of line segments ``S``."""
        return len(self.segments)

    @property
    def segment_joint(self) -> np.ndarray:
        """``(2 S,)`` read-only: the frame each segment end point is fixed in, ``0`` for the
        base and ``j + 1`` for joint ``j``; point ``2 k`` starts segment ``k``, ``2 k + 1``
        ends it (the layout of :meth:`segment_points`)."""
        return self._seg_joint

    @property
    def segment_local(self) -> np.ndarray:
        """``(2 S, 3)`` read-only: each segment end point in its :attr:`segment_joint`
        frame (constant: the links are rigid)."""
        return self._seg_local

    @property
    def segment_radii(self) -> np.ndarray:
        """``(S,)`` read-only: each segment's capsule radius (m)."""
        return self._seg_radius

    @property
    def max_radius(self) -> float:
        """The largest segment radius (m): the obstacles' expansion that holds for every
        segment (:attr:`Scene.expanded_obstacles`)."""
        return float(self._seg_radius.max())

    @property
    def radius_pad(self) -> np.ndarray:
        """``(S,)``: each segment's radius less :attr:`max_radius` (<= 0; zeros for one
        radius). A segment's own expansion of a box is the common one plus its pad."""
        return self._seg_radius - self.max_radius

    @property
    def per_segment_radii(self) -> bool:
        """Whether the segments' radii differ (else every segment has :attr:`link_radius`)."""
        return bool(np.any(self._seg_radius != self.link_radius))

    @property
    def tcp_index(self) -> int:
        """Index of :attr:`tcp_frame` in ``chain.frame_names``."""
        return self._tcp_index

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """``(B,)`` (or scalar) True where ``q: (B, dof)`` is inside the position limits."""
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)

    def reach(self) -> tuple[np.ndarray, float]:
        """Joint 1's origin ``(3,)`` (on its axis, so fixed) and an upper bound (m) of the
        TCP's distance from it: the summed lengths of the chain of joint origins to the
        TCP. A point farther away is out of reach for every configuration."""
        q0 = self.clip(np.zeros(self.dof))
        origins = self.joint_origins(q0)
        chain = np.vstack([origins[1:], self.tcp_pose(q0)[:3, 3]])
        return origins[1], float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum())

    def segment_reach(self) -> tuple[np.ndarray, float]:
        """Joint 1's origin ``(3,)`` and an upper bound (m) of the distance from it of every
        point of every segment, over all configurations. The chain is revolute, so the
        joint origins keep their distances: a point on joint ``i``'s frame is within the
        summed origin distances from joint 1 to joint ``i`` plus its offset; points on the
        base frame do not move. (An obstacle box farther away can meet no segment.)"""
        origins = self.joint_origins(self.clip(np.zeros(self.dof)))
        links = np.linalg.norm(np.diff(origins[1:], axis=0), axis=1)
        prefix = np.concatenate([[0.0, 0.0], np.cumsum(links)])  # frame i: joints 1 … i
        frame, local = self._seg_joint, self._seg_local
        fixed = np.linalg.norm(local - origins[1], axis=1)
        bound = np.where(frame == 0, fixed, prefix[frame] + np.linalg.norm(local, axis=1))
        return origins[1], float(bound.max())

    def clip(self, q: np.ndarray) -> np.ndarray:
        """``q`` clipped into the position limits (same shape)."""
        return np.clip(q, self.lower, self.upper)

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        """``base_T_tcp``: ``(B, 4, 4)`` for ``q: (B, dof)`` (``(4, 4)`` for ``(dof,)``)."""
        return frame_poses(self.chain, q, [self._tcp_index])[..., 0, :, :]

    def frame_pose(self, q: np.ndarray, frame: str) -> np.ndarray:
        """``base_T_frame`` of a chain frame: ``(B, 4, 4)`` or ``(4, 4)``."""
        return frame_poses(self.chain, q, [self.chain.frame_index(frame)])[..., 0, :, :]

    def joint_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every joint's frame (after its rotation) in the base frame, batched.

        ``q (B, dof)`` → ``base_R_joint (B, dof, 3, 3)`` and ``base_p_joint (B, dof, 3)``
        (the exact clearance check's :data:`~urplanner_core.clearance.JointFramesFn`).
        """
        return joint_frames(self.chain, np.asarray(q, dtype=float))

    def joint_origins(self, q: np.ndarray) -> np.ndarray:
        """Chain of joint origins ``p_0 … p_dof`` (base origin first): ``(B, dof + 1, 3)``."""
        q = np.asarray(q, dtype=float)
        joints = joint_poses(self.chain, q)
        origins = joints[..., :3, 3]
        zero = np.zeros(origins.shape[:-2] + (1, 3))
        return np.concatenate([zero, origins], axis=-2)

    def segment_points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Link segments and TCP pose in the base frame.

        Args:
            q: ``(B, dof)`` or ``(dof,)``.

        Returns:
            ``p_start (B, S, 3)``, ``p_end (B, S, 3)`` and ``base_T_tcp (B, 4, 4)``
            (without the batch axis for a single ``q``).
        """
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        qb = q[None] if single else q
        batch = qb.shape[0]
        rot, pos = joint_frames(self.chain, qb)
        # Index 0 is the base frame (identity), joint j is at index j + 1.
        rot = np.concatenate([np.broadcast_to(np.eye(3), (batch, 1, 3, 3)), rot], axis=1)
        pos = np.concatenate([np.zeros((batch, 1, 3)), pos], axis=1)
        pts = np.einsum("bkij,kj->bki", rot[:, self._seg_joint], self._seg_local)
        pts = (pts + pos[:, self._seg_joint]).reshape(batch, self.n_segments, 2, 3)
        tcp_joint = self.chain.frame_joint[self._tcp_index] + 1
        joint_T_tcp = self.chain.joint_T_frame[self._tcp_index]
        tcp = np.zeros((batch, 4, 4))
        tcp[:, :3, :3] = rot[:, tcp_joint] @ joint_T_tcp[:3, :3]
        tcp[:, :3, 3] = rot[:, tcp_joint] @ joint_T_tcp[:3, 3] + pos[:, tcp_joint]
        tcp[:, 3, 3] = 1.0
        if single:
            return pts[0, :, 0], pts[0, :, 1], tcp[0]
        return pts[:, :, 0], pts[:, :, 1], tcp

    def tcp_fixed_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Which segment end points are rigid in the TCP frame, and where.

        Returns ``fixed (2 S,)`` bool and ``tcp_p (2 S, 3)``: the points (layout of
        :attr:`segment_joint`) whose position in the TCP frame no joint changes (the hand's
        segments and, for the Panda, the flange end of the wrist's), and that position (zeros
        where not fixed). A goal pose alone places them, whatever configuration reaches it
        (:meth:`~urplanner_core.scene.goals.GoalCheck.pose_refusal`). Found numerically
        over configurations drawn within the limits, so it holds for any chain.
        """
        cached = self.__dict__.get("_tcp_fixed")
        if cached is not None:
            return cached
        rng = np.random.default_rng(0)
        q = rng.uniform(self.lower, self.upper, (8, self.dof))
        p_start, p_end, tcp = self.segment_points(q)
        pts = np.stack([p_start, p_end], axis=2).reshape(len(q), -1, 3)
        inv_r = np.transpose(tcp[:, :3, :3], (0, 2, 1))
        local = np.einsum("bij,bkj->bki", inv_r, pts - tcp[:, None, :3, 3])
        fixed = np.all(np.ptp(local, axis=0) < 1e-9, axis=1)
        tcp_p = np.where(fixed[:, None], local[0], 0.0)
        fixed.setflags(write=False)
        tcp_p.setflags(write=False)
        object.__setattr__(self, "_tcp_fixed", (fixed, tcp_p))
        return fixed, tcp_p

    def segment_lengths(self, q: np.ndarray) -> np.ndarray:
        """``(B, S)`` segment lengths ``L_j`` (constant for rigid links)."""
        start, end, _ = self.segment_points(q)
        return np.linalg.norm(end - start, axis=-1)


def models_dir() -> Path:
    """The ``models/`` directory: ``$URPLANNER_MODELS`` or the repository's ``models/``."""
    env = os.environ.get("URPLANNER_MODELS")
    if env:
        return Path(env)
    for start in (Path(__file__).resolve(), Path.cwd().resolve()):
        for parent in (start, *start.parents):
            candidate = parent / "models" / "robots"
            if candidate.is_dir():
                return parent / "models"
    raise RobotModelError("models/ directory not found: set URPLANNER_MODELS")


def available_robots() -> list[str]:
    """Names of the robots with a spec under ``models/robots``."""
    root = models_dir() / "robots"
    return sorted(p.parent.name for p in root.glob("*/robot.yaml"))


def load_robot(name_or_path: str | os.PathLike[str]) -> RobotModel:
    """Load a robot by spec name (``panda``), spec path (``robot.yaml``) or URDF path."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml"):
        return load_robot_spec(path)
    if path.suffix == ".urdf" or path.suffix == ".xml":
        if not path.exists():
            raise RobotModelError(f"URDF file not found: {path}")
        return robot_from_urdf(read_urdf(path), urdf_path=path)
    spec = models_dir() / "robots" / text / "robot.yaml"
    if not spec.is_file():
        raise RobotModelError(
            f"unknown robot '{text}': known robots are {', '.join(available_robots())}"
        )
    return load_robot_spec(spec)


def read_urdf(path: str | os.PathLike[str]) -> str:
    """The text of a URDF file: a regular UTF-8 file of at most 64 MiB
    (:mod:`urplanner_core.safe_io`), else :class:`RobotModelError` naming it."""
    try:
        return read_text_bounded(path, "URDF", TEXT_LIMIT)
    except InputFileError as exc:
        raise RobotModelError(str(exc)) from None
    except OSError as exc:
        raise RobotModelError(f"{path}: cannot read URDF: {exc.strerror or exc}") from None


def _read_spec(source: Path) -> object:
    try:
        return read_yaml(source, "robot spec")
    except YamlInputError as exc:
        raise RobotModelError(str(exc)) from None


def _spec_error(source: Path, key: str, why: str) -> RobotModelError:
    return RobotModelError(f"{source}: key '{key}': {why}")


def _require(data: Mapping[str, object], key: str, source: Path) -> object:
    if key not in data:
        raise _spec_error(source, key, "missing")
    return data[key]


def _xyz(value: object, source: Path, key: str) -> tuple[float, float, float]:
    if value is None:
        return (0.0, 0.0, 0.0)
    if not isinstance(value, list) or len(value) != 3:
        raise _spec_error(source, key, "must be a list of 3 numbers")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise _spec_error(source, key, "must be a list of 3 numbers") from None
    return out  # type: ignore[return-value]


def load_robot_spec(path: str | os.PathLike[str]) -> RobotModel:
    """Load ``robot.yaml`` (see ``models/robots/README.md``) into a :class:`RobotModel`."""
    source = Path(path)
    data = _read_spec(source)
    if not isinstance(data, dict):
        raise RobotModelError(f"{source}: a robot spec must be a YAML mapping")
    root = source.parent.parent
    urdf_rel = str(_require(data, "urdf", source))
    urdf_path = (root / urdf_rel).resolve()
    if not urdf_path.exists():
        raise _spec_error(source, "urdf", f"file not found: {urdf_path}")
    package_dirs = tuple((root / str(p)).resolve() for p in data.get("package_dirs", ["."]))
    joints = _require(data, "joints", source)
    if not isinstance(joints, list) or not all(isinstance(j, str) for j in joints):
        raise _spec_error(source, "joints", "must be a list of joint names")
    locked = data.get("locked_joints") or {}
    if not isinstance(locked, dict):
        raise _spec_error(source, "locked_joints", "must be a mapping joint → value")
    segments_raw = _require(data, "segments", source)
    if not isinstance(segments_raw, list) or not segments_raw:
        raise _spec_error(source, "segments", "must be a non-empty list")
    segments = []
    for i, seg in enumerate(segments_raw):
        key = f"segments[{i}]"
        if not isinstance(seg, dict) or "from" not in seg or "to" not in seg:
            raise _spec_error(source, key, "needs 'from' and 'to' ({frame, xyz})")
        ends = []
        for end in ("from", "to"):
            point = seg[end]
            if not isinstance(point, dict) or "frame" not in point:
                raise _spec_error(source, f"{key}.{end}", "needs a 'frame'")
            ends.append((str(point["frame"]), _xyz(point.get("xyz"), source, f"{key}.{end}")))
        seg_radius = seg.get("radius")
        if seg_radius is not None:
            try:
                seg_radius = float(seg_radius)
            except (TypeError, ValueError):
                raise _spec_error(source, f"{key}.radius", "must be a number (m)") from None
            if not (math.isfinite(seg_radius) and 0 < seg_radius <= 1.0):
                raise _spec_error(source, f"{key}.radius", "must be in (0, 1] m")
        segments.append(
            SegmentSpec(ends[0][0], ends[0][1], ends[1][0], ends[1][1], seg_radius)
        )
    accel = data.get("acceleration_limits")
    if accel is not None:
        if not isinstance(accel, list) or len(accel) != len(joints):
            raise _spec_error(source, "acceleration_limits", f"must list {len(joints)} values")
        accel = [float(a) for a in accel]
    radius = float(_require(data, "link_radius", source))
    collision = str(data.get("collision", "meshes"))
    if collision not in ("meshes", "capsules"):
        raise _spec_error(source, "collision", "must be 'meshes' or 'capsules'")
    return robot_from_urdf(
        read_urdf(urdf_path),
        urdf_path=urdf_path,
        name=str(data.get("name", source.parent.name)),
        joint_names=joints,
        base_frame=data.get("base_frame"),
        tcp_frame=_require(data, "tcp_frame", source),
        locked_joints={str(k): float(v) for k, v in locked.items()},
        segments=segments,
        link_radius=radius,
        acceleration_limits=accel,
        package_dirs=package_dirs,
        collision=collision,
    )


def _urdf_limits(xml: str, joint_names: Sequence[str]) -> tuple[np.ndarray, ...]:
    root = ET.fromstring(xml)
    by_name = {j.get("name"): j for j in root.iter("joint")}
    lower, upper, vel = [], [], []
    for name in joint_names:
        joint = by_name[name]
        limit = joint.find("limit")
        if joint.get("type") == "continuous" or limit is None:
            lo, hi = -math.pi, math.pi
            v = float(limit.get("velocity", 1.0)) if limit is not None else 1.0
        else:
            lo = float(limit.get("lower", -math.pi))
            hi = float(limit.get("upper", math.pi))
            v = float(limit.get("velocity", 1.0))
        if not lo < hi or v <= 0:
            raise RobotModelError(f"URDF joint '{name}': invalid limits")
        lower.append(lo)
        upper.append(hi)
        vel.append(v)
    return np.array(lower), np.array(upper), np.array(vel)


def robot_from_urdf(
    xml: str,
    *,
    urdf_path: Path | None = None,
    name: str | None = None,
    joint_names: Sequence[str] | None = None,
    base_frame: str | None = None,
    tcp_frame: str | None = None,
    locked_joints: Mapping[str, float] | None = None,
    segments: Sequence[SegmentSpec] | None = None,
    link_radius: float = DEFAULT_LINK_RADIUS,
    acceleration_limits: Sequence[float] | None = None,
    package_dirs: Sequence[Path] = (),
    collision: str = "meshes",
) -> RobotModel:
    """Build a model from URDF text (``robot_description``).

    Without ``joint_names`` every revolute/continuous joint is actuated; the others are
    locked at their ``locked_joints`` value or 0, and the model's ``locked_joints`` lists
    them all (the exact check needs each). Without ``segments`` one segment joins each pair
    of consecutive distinct joint origins and the last origin to the TCP, consolidating
    coincident origins as Sec. III-A does for the Panda/iiwa (links 1–2, 3–4, …). Without
    ``tcp_frame`` the last link is used.
    """
    import pinocchio as pin

    source = str(urdf_path) if urdf_path else "robot_description"
    try:
        full = pin.buildModelFromXML(xml)
        tree = ET.fromstring(xml)
    except (RuntimeError, ValueError, ET.ParseError) as exc:
        raise RobotModelError(f"{source}: cannot parse URDF: {exc}") from exc
    urdf_joints = {j.get("name"): j.get("type") for j in tree.iter("joint")}
    if joint_names is None:
        joint_names = [
            n for n in full.names[1:] if urdf_joints.get(n) in ("revolute", "continuous")
        ]
    missing = [j for j in joint_names if not full.existJointName(j)]
    if missing:
        raise RobotModelError(f"{source}: joints not in the URDF: {', '.join(missing)}")
    locked = dict(locked_joints or {})
    lock_ids = []
    q_ref = pin.neutral(full)
    for j in range(1, full.njoints):
        jname = full.names[j]
        if jname in joint_names:
            continue
        lock_ids.append(j)
        locked[jname] = float(locked.get(jname, 0.0))  # every locked joint, with its value
        q_ref[full.idx_qs[j]] = locked[jname]
    reduced = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full
    if [n for n in reduced.names[1:]] != list(joint_names):
        order = list(reduced.names[1:])
        raise RobotModelError(
            f"{source}: joints must be listed in chain order: {', '.join(order)}"
        )
    if base_frame is None:
        base_frame = _root_link(tree)
    if tcp_frame is None:
        tcp_frame = _last_link(tree)
    if segments is None:
        segments = _auto_segments(reduced, tcp_frame, base_frame)
    frame_names = sorted(
        {tcp_frame, *(s.from_frame for s in segments), *(s.to_frame for s in segments)}
    )
    try:
        chain = chain_from_pinocchio(reduced, frame_names, base_frame)
    except (KeyError, ValueError) as exc:
        raise RobotModelError(f"{source}: {exc}") from exc
    lower, upper, vel = _urdf_limits(xml, joint_names)
    if acceleration_limits is None:
        accel = np.full(len(joint_names), DEFAULT_ACCELERATION_LIMIT)
    else:
        accel = np.asarray(acceleration_limits, dtype=float)
        if accel.shape != (len(joint_names),) or np.any(accel <= 0):
            raise RobotModelError(f"{source}: acceleration_limits must be {len(joint_names)} > 0")
    return RobotModel(
        name=name or tree.get("name", "robot"),
        joint_names=tuple(joint_names),
        lower=lower,
        upper=upper,
        velocity_limits=vel,
        acceleration_limits=accel,
        base_frame=base_frame,
        tcp_frame=tcp_frame,
        link_radius=float(link_radius),
        segments=tuple(segments),
        chain=chain,
        urdf_path=urdf_path,
        urdf_xml=xml,
        package_dirs=tuple(package_dirs),
        locked_joints=locked,
        collision=collision,
    )


def robot_from_description(base: RobotModel, text: str) -> RobotModel:
    """The robot of URDF ``text``: with ``base``'s spec (name, joints, frames, segments,
    radius, acceleration limits) if the URDF has its joints and frames, else bare (segments
    from the joint origins). Meshes resolve against ``base``'s package folders."""
    try:
        return robot_from_urdf(
            text,
            name=base.name,
            joint_names=base.joint_names,
            base_frame=base.base_frame,
            tcp_frame=base.tcp_frame,
            locked_joints=base.locked_joints,
            segments=base.segments,
            link_radius=base.link_radius,
            acceleration_limits=base.acceleration_limits,
            package_dirs=base.package_dirs,
            collision=base.collision,
        )
    except RobotModelError as exc:
        if "cannot parse URDF" in str(exc):
            raise
        return robot_from_urdf(text, package_dirs=base.package_dirs)


def _root_link(tree: ET.Element) -> str | None:
    children = {
        j.find("child").get("link") for j in tree.iter("joint") if j.find("child") is not None
    }
    for link in tree.iter("link"):
        if link.get("name") not in children:
            return link.get("name")
    return None


def _last_link(tree: ET.Element) -> str:
    parents = {j.find("parent").get("link") for j in tree.iter("joint")}
    leaves = [link.get("name") for link in tree.iter("link") if link.get("name") not in parents]
    if not leaves:
        raise RobotModelError("URDF has no leaf link to use as TCP")
    return leaves[-1]


def _auto_segments(reduced: object, tcp_frame: str, base_frame: str) -> list[SegmentSpec]:
    """Consecutive distinct joint origins (coincident ones consolidated) plus the TCP."""
    import pinocchio as pin

    data = reduced.createData()
    q0 = pin.neutral(reduced)
    pin.framesForwardKinematics(reduced, data, q0)
    frames = [base_frame] + [_joint_frame(reduced, j) for j in range(1, reduced.njoints)]
    frames.append(tcp_frame)
    points = []
    for frame in frames:
        points.append(data.oMf[reduced.getFrameId(frame)].translation.copy())
    keep = [0]
    for i in range(1, len(frames)):
        if np.linalg.norm(points[i] - points[keep[-1]]) > 1e-3:
            keep.append(i)
    zero = (0.0, 0.0, 0.0)
    return [
        SegmentSpec(frames[a], zero, frames[b], zero)
        for a, b in zip(keep[:-1], keep[1:], strict=True)
    ]


def _joint_frame(model: object, joint_id: int) -> str:
    for frame in model.frames:
        if frame.parentJoint == joint_id and frame.placement.isIdentity():
            return frame.name
    raise RobotModelError(f"no frame on joint '{model.names[joint_id]}'")


def robot_from_dh(
    rows: Sequence[DHRow],
    *,
    name: str,
    convention: str = "modified",
    lower: Sequence[float],
    upper: Sequence[float],
    velocity_limits: Sequence[float],
    acceleration_limits: Sequence[float],
    link_radius: float,
    flange: DHRow | None = None,
    tcp_T: np.ndarray | None = None,
    joint_names: Sequence[str] | None = None,
) -> RobotModel:
    """Build a model from a DH table (Eq. 3.1); segments join consecutive distinct origins."""
    names = list(joint_names or [f"joint{i + 1}" for i in range(len(rows))])
    chain = chain_from_dh(rows, convention, names, flange=flange, tcp_T=tcp_T)
    tcp = chain.frame_names[-1]
    poses = frame_poses(chain, np.zeros(len(rows)))
    keep = [0]
    for i in range(1, len(chain.frame_names)):
        if np.linalg.norm(poses[i, :3, 3] - poses[keep[-1], :3, 3]) > 1e-3:
            keep.append(i)
    if keep[-1] != len(chain.frame_names) - 1:
        keep.append(len(chain.frame_names) - 1)
    zero = (0.0, 0.0, 0.0)
    segments = [
        SegmentSpec(chain.frame_names[a], zero, chain.frame_names[b], zero)
        for a, b in zip(keep[:-1], keep[1:], strict=True)
    ]
    return RobotModel(
        name=name,
        joint_names=tuple(names),
        lower=np.asarray(lower, dtype=float),
        upper=np.asarray(upper, dtype=float),
        velocity_limits=np.asarray(velocity_limits, dtype=float),
        acceleration_limits=np.asarray(acceleration_limits, dtype=float),
        base_frame="dh_frame_0",
        tcp_frame=tcp,
        link_radius=float(link_radius),
        segments=tuple(segments),
        chain=chain,
        collision="capsules",
    )


def load_robot_dh(
    name_or_spec: str | os.PathLike[str], link_radius: float | None = None
) -> RobotModel:
    """The paper's form of a shipped robot: its spec's ``dh`` table with the spec's limits.

    The ``dh`` block has ``convention`` (``standard`` | ``modified``), ``a``, ``d`` (m),
    ``alpha_deg``, ``theta_offset_deg`` per joint and an optional ``flange`` row (the last
    frame is the TCP). Segments join consecutive distinct DH origins (Sec. III-A); the
    model has no URDF, so its exact collision geometry is the capsules.
    """
    ref = Path(str(name_or_spec))
    spec = (
        ref
        if ref.suffix in (".yaml", ".yml")
        else models_dir() / "robots" / str(ref) / "robot.yaml"
    )
    urdf_model = load_robot_spec(spec)
    data = _read_spec(spec)
    dh = data.get("dh") if isinstance(data, dict) else None
    if not isinstance(dh, dict):
        raise _spec_error(spec, "dh", "missing: this robot has no DH table")
    n = urdf_model.dof
    try:
        cols = {k: [float(v) for v in dh[k]] for k in ("a", "d", "alpha_deg")}
        offsets = [float(v) for v in dh.get("theta_offset_deg", [0.0] * n)]
    except (KeyError, TypeError, ValueError) as exc:
        raise _spec_error(spec, "dh", f"needs a, d, alpha_deg lists of numbers ({exc})") from None
    if any(len(v) != n for v in (*cols.values(), offsets)):
        raise _spec_error(spec, "dh", f"every column needs {n} values")
    rows = [
        DHRow(
            cols["a"][i],
            math.radians(cols["alpha_deg"][i]),
            cols["d"][i],
            math.radians(offsets[i]),
        )
        for i in range(n)
    ]
    flange = None
    if isinstance(dh.get("flange"), dict):
        f = dh["flange"]
        flange = DHRow(
            float(f.get("a", 0.0)),
            math.radians(float(f.get("alpha_deg", 0.0))),
            float(f.get("d", 0.0)),
            math.radians(float(f.get("theta_offset_deg", 0.0))),
        )
    return robot_from_dh(
        rows,
        name=f"{urdf_model.name}_dh",
        convention=str(dh.get("convention", "modified")),
        lower=urdf_model.lower,
        upper=urdf_model.upper,
        velocity_limits=urdf_model.velocity_limits,
        acceleration_limits=urdf_model.acceleration_limits,
        link_radius=link_radius or urdf_model.link_radius,
        flange=flange,
        joint_names=urdf_model.joint_names,
    )
