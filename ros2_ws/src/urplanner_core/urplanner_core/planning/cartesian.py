"""Cartesian (straight-line) tool motion with allowed contacts: MoveIt's
``compute_cartesian_path`` in the core.

The TCP moves along straight lines through a list of waypoint poses (the first line starts
at the start configuration's TCP pose), its orientation slerped between them. The lines
are cut into poses at most ``max_step`` m (and ``max_rotation_step`` rad) apart, and each
is solved by damped-least-squares differential IK from the configuration before (the
chain's geometric Jacobian of :mod:`~urplanner_core.planning.ik`; a joint at its limit
drops out of the step, so a redundant arm moves around it). Each pose must be reached
within ``path_tolerance`` of the line, and so must the joint-space midpoint of each step
(a step that bends away from the line is bisected, up to :data:`MAX_BISECTIONS` times).

The joint path is then checked as every plan is, first failure first:

1. MoveIt's relative jump test (``jump_threshold`` > 0): no step longer (summed joint
   change) than ``jump_threshold`` times the mean step, on paths of at least
   :data:`MIN_STEPS_FOR_JUMP` steps;
2. the parameterized space (segments vs obstacles expanded by a_r + a_o), densified to
   ``shortcut_config.check_step`` rad;
3. the exact check (pinocchio + coal, real boxes) densified to ``exact_step`` rad: every
   distance must be > 0.

**Allowed contacts.** ``allowed_contacts`` names obstacles the *hand* may come closer to
than the safety margin, or touch: the hand's segments are not tested against them in
(2), nor the hand's geometry in (3) (:meth:`ExactClearance.allowing`). As in MoveIt's
allowed collision matrix those pairs are not checked at all; every other pair keeps the
full check, so an allowed obstacle still stops the forearm or the wrist. *The hand* is
the rigid body of the last actuated joint:

* exact check (:func:`hand_links`): the links whose geometry has the last actuated joint
  as its parent joint: for the Panda ``panda_link7`` (the flange, which turns with joint
  7), ``panda_hand`` and the locked fingers, not ``panda_link6``; for the iiwa
  ``iiwa_link_7``; held objects (``attached:<name>``) too, being rigid in the TCP frame;
* parameterized space (:func:`hand_segments`): the segments whose both end points are
  fixed in the last joint's frame: for the Panda the flange-to-TCP and the hand's cross
  segments (``segment_joint == dof``); for the iiwa its wrist-to-TCP segment, whose wrist
  end lies on the flange axis (so near an allowed obstacle the iiwa's wrist keeps only the
  exact check's "no contact", not the margin).

The answer is the feasible prefix (MoveIt's semantics): ``error_code`` SUCCESS with the
achieved ``fraction`` of the path in [0, 1] and a ``message`` saying what stopped it (the
obstacle and link, the joint limit, the IK, the jump). The prefix is timed with TOPP-RA
(:func:`~urplanner_core.planning.timing.time_parameterize`) and its timed samples are
exact-checked (:func:`~urplanner_core.planning.finish.exact_check`, the allowed pairs
skipped) as the pipeline does: a timed prefix in contact is shortened to before the
contact, so no answer is ever in contact with a non-allowed obstacle. With
``avoid_collisions=False`` steps 2 and 3 are skipped, but that final exact check is not.

Request errors are MoveIt codes (:mod:`~urplanner_core.planning.errors`): NaN or non-rigid
waypoints, bad steps or tolerances and unknown allowed obstacles are
INVALID_GOAL_CONSTRAINTS, the start state is checked as a planning request's is
(a start touching only allowed obstacles with the hand is accepted: a retreat from a
grasp).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from urplanner_core.clearance import ExactClearance
from urplanner_core.env.space import densify
from urplanner_core.geometry.pose import rotation_angle, rotvec_of
from urplanner_core.geometry.slab import segment_box_overlap
from urplanner_core.planning import errors
from urplanner_core.planning.config import PipelineConfig
from urplanner_core.planning.finish import exact_check
from urplanner_core.planning.ik import geometric_jacobian, pose_residual
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.request import PlanningRequest, Rejected, _limits, _start_state
from urplanner_core.planning.timing import TimedTrajectory, TimingError, time_parameterize
from urplanner_core.robot.model import RobotModel
from urplanner_core.scene.scene import Scene

#: Name of the planner in the returned :class:`JointPath`.
PLANNER_NAME = "cartesian"
#: MoveIt's ``MIN_STEPS_FOR_JUMP_THRESH``: shorter paths skip the relative jump test.
MIN_STEPS_FOR_JUMP = 10
#: A step whose joint-space midpoint leaves the line is bisected at most this many times.
MAX_BISECTIONS = 4
#: Times a timed prefix found in contact is shortened; after that nothing is kept.
MAX_SHORTENINGS = 8
#: Differential IK: iterations per pose, damping λ, largest joint change per iteration
#: (rad), weight of the rotation error (m/rad), and the fractions of the path tolerances
#: it aims for and accepts.
IK_ITERATIONS = 60
IK_DAMPING = 0.01
IK_STEP_LIMIT = 0.2
IK_ORIENTATION_WEIGHT = 0.3
#: Gain of the null-space motion toward the middle of the joint ranges (rad per iteration
#: at a joint's limit is ``IK_CENTRING / half range``).
IK_CENTRING = 0.05
IK_AIM = 0.05
IK_ACCEPT = 0.5
#: Random configurations :func:`hand_segments` compares the segments' end points over.
HAND_PROBES = 8
#: Segment-box pairs per batch of the parameterized-space check (bounds its memory).
MARGIN_BATCH_PAIRS = 1 << 18


@dataclass(frozen=True)
class CartesianRequest:
    """A straight-line tool motion, in the robot base frame and joint order.

    Attributes:
        waypoints: ``(K, 4, 4)`` (or one ``(4, 4)``) ``base_T_tcp`` poses; the first line
            runs from the start configuration's TCP pose to ``waypoints[0]``.
        q_start: ``(dof,)`` start configuration (rad).
        max_step: largest TCP travel between interpolated poses (m; MoveIt's eef_step).
        max_rotation_step: largest TCP rotation between them (rad; 0 = no bound).
        jump_threshold: MoveIt's relative joint-space jump limit (0 = off): no step may
            exceed it times the mean step.
        path_tolerance: how far the TCP may leave the line (m; 0 = the pipeline's
            ``position_tolerance``, 1 mm), at every interpolated pose and step midpoint.
        orientation_tolerance: how far its orientation may leave the slerp (rad; 0 = the
            pipeline's ``orientation_tolerance``, 0.01 rad).
        allowed_contacts: obstacles the hand may approach below the safety margin or
            touch (the module docstring).
        avoid_collisions: check the path while planning; ``False`` leaves only the final
            exact check of the timed trajectory (it never returns a contact).
        velocity_scaling, acceleration_scaling: fractions of the limits (0 = default).
        timeout: wall-clock budget of the IK march (s; 0 = the pipeline's default).
    """

    waypoints: np.ndarray | Sequence[np.ndarray]
    q_start: np.ndarray
    max_step: float = 0.01
    max_rotation_step: float = 0.05
    jump_threshold: float = 0.0
    path_tolerance: float = 0.0
    orientation_tolerance: float = 0.0
    allowed_contacts: tuple[str, ...] = ()
    avoid_collisions: bool = True
    velocity_scaling: float = 0.0
    acceleration_scaling: float = 0.0
    timeout: float = 0.0


@dataclass(frozen=True)
class CartesianResponse:
    """The answer to a :class:`CartesianRequest`.

    Attributes:
        error_code: a MoveIt code; SUCCESS whenever the request was valid, whatever the
            fraction (MoveIt's semantics).
        message: why the motion stopped short (the obstacle and link, the joint limit, the
            IK, the jump), and the allowed contacts used.
        fraction: achieved share of the path, in [0, 1]: TCP path length (the rotation
            angle for a path without translation).
        stopped_by: ``""`` (complete), ``"collision"`` (parameterized space), ``"contact"``
            (exact check), ``"joint_limit"``, ``"no_ik"``, ``"deviation"`` (the tool would
            leave the line), ``"jump"``, ``"timeout"``.
        trajectory: the timed, exact-checked prefix; ``None`` when nothing moves
            (``fraction`` 0, or waypoints at the start pose).
        path: its joint waypoints (the interpolated poses' configurations).
        min_clearance: exact minimum distance (m) along the trajectory over the pairs that
            are not allowed (``inf`` without obstacles).
        allowed: the obstacles the hand was allowed to touch (as requested, validated,
            duplicates dropped).
        allowed_used: ``"link/obstacle"`` for each allowed obstacle the hand came closer
            to than the safety offset a_o (the allowance was used), with its closest link.
        contact_clearance: the smallest exact distance (m) between the hand and an allowed
            obstacle along the trajectory (NaN without allowed contacts).
        planning_time: wall time of the request (s).
        position_error, orientation_error: of the trajectory's last point to the path's
            pose where it stopped (the last waypoint when complete) (m, rad).
        path_deviation: largest distance (m) of the TCP at the timed samples from the lines.
    """

    error_code: int
    message: str
    fraction: float = 0.0
    stopped_by: str = ""
    trajectory: TimedTrajectory | None = None
    path: JointPath | None = None
    min_clearance: float = math.nan
    allowed: tuple[str, ...] = ()
    allowed_used: tuple[str, ...] = ()
    contact_clearance: float = math.nan
    planning_time: float = 0.0
    position_error: float = math.nan
    orientation_error: float = math.nan
    path_deviation: float = math.nan

    @property
    def success(self) -> bool:
        """The request was valid and answered (``fraction`` says how far it got)."""
        return self.error_code == errors.SUCCESS

    @property
    def complete(self) -> bool:
        """The whole path was achieved."""
        return self.success and self.fraction >= 1.0


def hand_links(robot: RobotModel, exact: ExactClearance) -> tuple[str, ...]:
    """The exact check's links of the hand: those whose geometry is rigid in the frame of
    the last actuated joint (for the Panda ``panda_link7``, ``panda_hand`` and the locked
    fingers; held objects as ``attached:<name>``)."""
    return exact.links_moving_with(robot.joint_names[-1])


def hand_segments(robot: RobotModel) -> np.ndarray:
    """``(S,)`` True for the hand's segments: both end points fixed in the frame of the
    last actuated joint. That is every point of that frame (:attr:`RobotModel.segment_joint`
    ``== dof``), and a point of an earlier frame that lies on the joints' axes after it
    (the iiwa's wrist centre on the flange axis). Found numerically: the end points,
    expressed in the last joint's frame, stay put over :data:`HAND_PROBES` configurations."""
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (HAND_PROBES, robot.dof))
    p_start, p_end, _ = robot.segment_points(q)
    rot, pos = robot.joint_frames(q)
    r_last, p_last = rot[:, -1], pos[:, -1]

    def fixed(points: np.ndarray) -> np.ndarray:
        local = np.einsum("bji,bsj->bsi", r_last, points - p_last[:, None])
        return np.ptp(local, axis=0).max(axis=-1) < 1e-7

    return fixed(p_start) & fixed(p_end)


@dataclass(frozen=True)
class _Line:
    """One straight line of the path: from pose ``a`` to pose ``b``; ``start`` is the
    progress at ``a`` and ``span`` the progress along it (m of TCP travel, or rad of
    rotation for a path without translation)."""

    p_a: np.ndarray
    p_b: np.ndarray
    r_a: np.ndarray
    rotvec: np.ndarray
    start: float
    span: float
    steps: int

    def pose(self, t: float) -> np.ndarray:
        """``(4, 4)`` the pose at ``t`` in [0, 1]: lerp of the position, slerp of the
        orientation."""
        out = np.eye(4)
        out[:3, 3] = self.p_a + t * (self.p_b - self.p_a)
        out[:3, :3] = self.r_a @ Rotation.from_rotvec(t * self.rotvec).as_matrix()
        return out

    def deviation(self, base_T_tcp: np.ndarray, t: float) -> tuple[float, float]:
        """Distance (m) of a TCP pose from the line segment and angle (rad) from the slerp
        at ``t``."""
        p = base_T_tcp[:3, 3]
        d = self.p_b - self.p_a
        denom = float(d @ d)
        s = 0.0 if denom < 1e-18 else min(1.0, max(0.0, float((p - self.p_a) @ d) / denom))
        pos = float(np.linalg.norm(p - (self.p_a + s * d)))
        rot = float(rotation_angle(base_T_tcp[:3, :3], self.pose(t)[:3, :3]))
        return pos, rot


@dataclass
class _Stop:
    """Why the march (or a check of its path) ended early."""

    kind: str
    why: str


@dataclass(frozen=True)
class _Settings:
    """A validated request (the lines once the start is checked)."""

    poses: np.ndarray
    q_start: np.ndarray
    pos_tol: float
    rot_tol: float
    jump_threshold: float
    velocity_scaling: float
    acceleration_scaling: float
    timeout: float
    allowed: tuple[str, ...]
    avoid_collisions: bool
    max_step: float
    max_rotation_step: float
    lines: tuple[_Line, ...] = ()
    total: float = 0.0


class _Context:
    """What one request checks with: the scene, the full and the allowed exact checkers,
    the hand's segment x allowed box mask."""

    def __init__(self, scene: Scene, exact: ExactClearance, allowed: tuple[str, ...]) -> None:
        self.scene = scene
        self.exact = exact
        self.hand = hand_links(scene.robot, exact)
        self.view = exact.allowing(self.hand, allowed) if allowed else exact
        boxes = scene.expanded_obstacles
        allowed_box = np.isin(np.array(boxes.names, dtype=object), list(allowed))
        self.skip = hand_segments(scene.robot)[:, None] & allowed_box[None, :]

    def margin_hit(self, q: np.ndarray) -> tuple[int, int, int] | None:
        """The first configuration of ``q (N, dof)`` whose segments overlap an expanded box
        (the hand's x allowed pairs skipped), with the segment and box; ``None``: free."""
        scene = self.scene
        boxes = scene.expanded_obstacles
        if boxes.count == 0 or len(q) == 0:
            return None
        segments = scene.robot.n_segments
        batch = max(1, MARGIN_BATCH_PAIRS // (segments * boxes.count))
        for first in range(0, len(q), batch):
            p_start, p_end, _ = scene.robot.segment_points(q[first : first + batch])
            ovl = segment_box_overlap(p_start, p_end, boxes, scene.segment_pad)
            ovl[:, self.skip] = 0.0
            hit = (ovl > 0.0).reshape(len(ovl), -1)
            rows = np.flatnonzero(hit.any(axis=1))
            if rows.size:
                k = int(rows[0])
                seg, box = divmod(int(np.argmax(hit[k])), boxes.count)
                return first + k, seg, box
        return None

    def segment_label(self, k: int) -> str:
        """A segment of the robot, for messages."""
        seg = self.scene.robot.segments[k]
        held = getattr(seg, "attached", "")
        if held:
            return f"the held object '{held}'"
        return f"the {seg.from_frame} -> {seg.to_frame} segment"


def plan_cartesian(
    scene: Scene,
    exact: ExactClearance,
    request: CartesianRequest,
    config: PipelineConfig | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> CartesianResponse:
    """Plan a straight-line tool motion (module docstring): the feasible prefix, timed and
    exact-checked, with the achieved fraction. ``exact`` is the scene's exact checker
    (:func:`~urplanner_core.verify.exact_clearance`); ``config`` supplies the defaults,
    bounds, check steps and timing settings (default :class:`PipelineConfig`)."""
    t0 = clock()
    cfg = config or PipelineConfig()
    try:
        settings = _validate(scene, request, cfg)
        ctx = _Context(scene, exact, settings.allowed)
        q_start = _checked_start(ctx, settings)
    except Rejected as exc:
        return CartesianResponse(exc.code, str(exc), planning_time=clock() - t0)
    lines, total = _lines(
        scene.robot.tcp_pose(q_start), settings.poses, settings.max_step,
        settings.max_rotation_step,
    )  # fmt: skip
    settings = dataclasses.replace(settings, lines=lines, total=total)
    deadline = t0 + settings.timeout
    q_path, progress, targets, stop = _march(scene.robot, settings, q_start, clock, deadline)
    n, stop = _checked_prefix(ctx, settings, cfg, q_path, stop)
    return _finish(ctx, settings, cfg, q_path[:n], progress[:n], targets[:n], stop, clock, t0)


# -- validation ----------------------------------------------------------------------------


def _invalid(message: str) -> Rejected:
    return Rejected(errors.INVALID_GOAL_CONSTRAINTS, message)


def _waypoints(raw: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    """The waypoints as ``(K, 4, 4)`` rigid poses; :class:`Rejected` naming the bad one."""
    try:
        poses = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise _invalid("waypoints must be 4x4 poses") from None
    if poses.shape == (4, 4):
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise _invalid(f"waypoints must be (K, 4, 4) poses with K >= 1, got {poses.shape}")
    for k, pose in enumerate(poses):
        if not np.all(np.isfinite(pose)):
            raise _invalid(f"waypoint {k} has NaN or inf entries")
        rot = pose[:3, :3]
        if (
            np.abs(rot.T @ rot - np.eye(3)).max() > 1e-6
            or np.linalg.det(rot) < 0
            or np.abs(pose[3] - [0, 0, 0, 1]).max() > 1e-12
        ):
            raise _invalid(f"waypoint {k}: orientation is not a proper rotation")
    return poses


def _validate(scene: Scene, request: CartesianRequest, cfg: PipelineConfig) -> _Settings:
    """The request checked and its defaults filled in (the start not yet)."""
    poses = _waypoints(request.waypoints)
    vel, acc, _, _, timeout = _limits(
        PlanningRequest(
            np.eye(4),
            request.q_start,
            velocity_scaling=request.velocity_scaling,
            acceleration_scaling=request.acceleration_scaling,
            timeout=request.timeout,
        ),
        cfg,
    )
    for label, value, positive in (
        ("max_step", request.max_step, True),
        ("max_rotation_step", request.max_rotation_step, False),
        ("jump_threshold", request.jump_threshold, False),
        ("path_tolerance", request.path_tolerance, False),
        ("orientation_tolerance", request.orientation_tolerance, False),
    ):
        if not (math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)):
            bound = "> 0" if positive else ">= 0"
            raise _invalid(f"{label} must be a finite number {bound}, got {value}")
    pos_tol = request.path_tolerance or cfg.position_tolerance
    rot_tol = request.orientation_tolerance or cfg.orientation_tolerance
    for label, value, low, unit in (
        ("path_tolerance", pos_tol, cfg.min_position_tolerance, "m"),
        ("orientation_tolerance", rot_tol, cfg.min_orientation_tolerance, "rad"),
    ):
        if value < low:
            raise _invalid(
                f"{label} {value:g} {unit} is below the smallest the planner reaches "
                f"reliably, {low:g} {unit}"
            )
    allowed = tuple(dict.fromkeys(str(n) for n in request.allowed_contacts))
    unknown = [n for n in allowed if n not in scene.obstacles.names]
    if unknown:
        names = scene.obstacles.names
        known = ", ".join(names[:20]) + (f", ... ({len(names)} in all)" if names[20:] else "")
        raise _invalid(
            f"allowed_contacts: unknown obstacle(s) {', '.join(repr(n) for n in unknown)} "
            f"(obstacles of scene '{scene.name}': {known or 'none'})"
        )
    return _Settings(
        poses=poses,
        q_start=np.asarray(request.q_start),
        pos_tol=pos_tol,
        rot_tol=rot_tol,
        jump_threshold=float(request.jump_threshold),
        velocity_scaling=vel,
        acceleration_scaling=acc,
        timeout=timeout,
        allowed=allowed,
        avoid_collisions=bool(request.avoid_collisions),
        max_step=float(request.max_step),
        max_rotation_step=float(request.max_rotation_step),
    )


def _lines(
    start: np.ndarray, poses: np.ndarray, max_step: float, max_rotation_step: float
) -> tuple[tuple[_Line, ...], float]:
    """The path's lines from the start TCP pose through the waypoints (those that neither
    move nor turn the tool dropped), each with its number of interpolation steps and
    progress, and the total progress. Progress is TCP travel (m), or the rotation angle
    (rad) for a path without translation."""
    points = np.concatenate([start[None, :3, 3], poses[:, :3, 3]])
    by_length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) > 1e-9
    lines: list[_Line] = []
    progress = 0.0
    previous = start
    for pose in poses:
        p_a, p_b = previous[:3, 3], pose[:3, 3]
        r_a = previous[:3, :3]
        rotvec = rotvec_of(r_a.T @ pose[:3, :3])
        length = float(np.linalg.norm(p_b - p_a))
        angle = float(np.linalg.norm(rotvec))
        previous = pose
        if length < 1e-9 and angle < 1e-9:
            continue
        steps = max(1, math.ceil(length / max_step - 1e-9))
        if max_rotation_step > 0.0:
            steps = max(steps, math.ceil(angle / max_rotation_step - 1e-9))
        span = length if by_length else angle
        lines.append(_Line(p_a, p_b, r_a, rotvec, progress, span, steps))
        progress += span
    return tuple(lines), progress


def _checked_start(ctx: _Context, settings: _Settings) -> np.ndarray:
    """The start checked as a planning request's (:func:`_start_state`, but a start within
    the margin gets no escape line); a start within
    the margin of (or touching) allowed obstacles only with the hand is accepted, and
    with ``avoid_collisions`` off only the exact check applies."""
    try:
        q, escape, clearance = _start_state(settings.q_start, ctx.scene, ctx.exact)
        if escape is None:
            return q
        # A straight tool line starts where the tool is: no escape line in front of it.
        raise Rejected(
            errors.START_STATE_IN_COLLISION,
            "start state overlaps an obstacle expanded by the safety margin a_r + a_o "
            f"(exact clearance {clearance:.4f} m)",
        )
    except Rejected as exc:
        lenient = settings.allowed or not settings.avoid_collisions
        if exc.code != errors.START_STATE_IN_COLLISION or not lenient:
            raise
    q = settings.q_start
    if settings.avoid_collisions:
        hit = ctx.margin_hit(q[None])
        if hit is not None:
            _, seg, box = hit
            raise Rejected(
                errors.START_STATE_IN_COLLISION,
                f"start state: {ctx.segment_label(seg)} overlaps obstacle "
                f"'{ctx.scene.expanded_obstacles.names[box]}' expanded by the safety margin",
            )
    dist = float(ctx.view.distances(q[None])[0])
    if dist <= 0.0:
        result = ctx.view.check_path(q[None])
        raise Rejected(
            errors.START_STATE_IN_COLLISION,
            f"start state: {result.link} is in contact with obstacle '{result.obstacle}' "
            f"(exact distance {dist:.4f} m)",
        )
    return q


# -- the IK march --------------------------------------------------------------------------


def _solve(
    robot: RobotModel, q0: np.ndarray, target: np.ndarray, pos_tol: float, rot_tol: float
) -> tuple[np.ndarray, float, float]:
    """Damped least squares from ``q0`` toward ``target``, joints clipped into their limits
    (a joint at a limit that the step pushes outward drops out of it). Returns the
    configuration and its position and rotation errors (m, rad)."""
    lo, hi = robot.lower, robot.upper
    mid, half_range = 0.5 * (lo + hi), 0.5 * (hi - lo)
    tcp = robot.tcp_index
    weight = np.array([1.0, 1.0, 1.0] + [IK_ORIENTATION_WEIGHT] * 3)
    aim_p, aim_r = IK_AIM * pos_tol, IK_AIM * rot_tol
    q = q0.copy()
    for _ in range(IK_ITERATIONS):
        e_pos, e_rot, poses = pose_residual(robot, q[None], target, tcp)
        pos_err, rot_err = float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot))
        if pos_err <= aim_p and rot_err <= aim_r:
            return q, pos_err, rot_err
        jac = geometric_jacobian(robot, poses)[0] * weight[:, None]
        err = np.concatenate([e_pos[0], e_rot[0]]) * weight
        free = np.ones(robot.dof, dtype=bool)
        for _pass in range(2):
            j_free = jac * free[None, :]
            pinv = j_free.T @ np.linalg.inv(j_free @ j_free.T + IK_DAMPING**2 * np.eye(6))
            dq = pinv @ err
            # The redundancy moves the joints toward the middle of their ranges (in the
            # null space of the task), so a joint near a limit gets room before it is
            # needed there.
            centring = -IK_CENTRING * (q - mid) / half_range**2 * free
            dq += (np.eye(robot.dof) - pinv @ j_free) @ centring
            blocked = ((q <= lo + 1e-12) & (dq < 0.0)) | ((q >= hi - 1e-12) & (dq > 0.0))
            if not np.any(blocked & free):
                break
            free &= ~blocked
        dq /= max(1.0, float(np.abs(dq).max()) / IK_STEP_LIMIT)
        q_next = np.clip(q + dq, lo, hi)
        if np.abs(q_next - q).max() < 1e-12:
            break  # stuck against the limits
        q = q_next
    e_pos, e_rot, _ = pose_residual(robot, q[None], target, tcp)
    return q, float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot))


def _ik_stop(robot: RobotModel, q: np.ndarray, pos_err: float, rot_err: float) -> _Stop:
    """Why a pose was not reached: a joint held at its limit, else the IK."""
    at_low = np.flatnonzero(q <= robot.lower + 1e-9)
    at_high = np.flatnonzero(q >= robot.upper - 1e-9)
    if at_low.size or at_high.size:
        j = int(at_low[0]) if at_low.size else int(at_high[0])
        side, value = ("lower", robot.lower[j]) if at_low.size else ("upper", robot.upper[j])
        return _Stop(
            "joint_limit",
            f"{robot.joint_names[j]} is at its {side} limit ({value:.4f} rad) and the next "
            f"pose is off by {pos_err * 1e3:.2f} mm / {rot_err:.4f} rad",
        )
    return _Stop(
        "no_ik",
        f"no IK solution near the previous configuration (off by {pos_err * 1e3:.2f} mm / "
        f"{rot_err:.4f} rad: out of reach, or near a singularity)",
    )


def _march(
    robot: RobotModel,
    settings: _Settings,
    q_start: np.ndarray,
    clock: Callable[[], float],
    deadline: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, _Stop | None]:
    """Solve the interpolated poses one after the other. Returns the configurations
    ``(T, dof)`` (the start first), their progress ``(T,)``, their target poses
    ``(T, 4, 4)`` and why it stopped early (``None``: it reached the end)."""
    accept_p, accept_r = IK_ACCEPT * settings.pos_tol, IK_ACCEPT * settings.rot_tol
    q_prev = q_start
    path, progress = [q_start], [0.0]
    targets = [robot.tcp_pose(q_start)]
    for line in settings.lines:
        t_prev = 0.0
        pending = list(np.linspace(1.0, 0.0, line.steps + 1)[:-1])  # a stack: last first
        depth = {float(t): 0 for t in pending}
        while pending:
            if clock() > deadline:
                return _stacked(path, progress, targets, _Stop(
                    "timeout", f"the IK took longer than the timeout {settings.timeout:g} s"
                ))  # fmt: skip
            t = float(pending[-1])
            target = line.pose(t)
            q, pos_err, rot_err = _solve(robot, q_prev, target, settings.pos_tol, settings.rot_tol)
            if pos_err > accept_p or rot_err > accept_r:
                return _stacked(path, progress, targets, _ik_stop(robot, q, pos_err, rot_err))
            t_mid = 0.5 * (t_prev + t)
            dev_p, dev_r = line.deviation(robot.tcp_pose(0.5 * (q_prev + q)), t_mid)
            if dev_p > settings.pos_tol or dev_r > settings.rot_tol:
                if depth[t] < MAX_BISECTIONS:
                    pending.append(t_mid)
                    depth[t_mid] = depth[t] + 1
                    continue
                return _stacked(path, progress, targets, _Stop(
                    "deviation",
                    f"the tool would leave the line by {dev_p * 1e3:.2f} mm / {dev_r:.4f} rad "
                    "between two poses (a large joint motion: near a singularity?)",
                ))  # fmt: skip
            pending.pop()
            path.append(q)
            progress.append(line.start + t * line.span)
            targets.append(target)
            q_prev, t_prev = q, t
    return _stacked(path, progress, targets, None)


def _stacked(
    path: list[np.ndarray], progress: list[float], targets: list[np.ndarray], stop: _Stop | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, _Stop | None]:
    return np.array(path), np.array(progress), np.array(targets), stop


# -- the checks of the joint path ----------------------------------------------------------


def _jump(q_path: np.ndarray, threshold: float) -> tuple[int, _Stop] | None:
    """MoveIt's relative jump test: the waypoints to keep and why, or ``None``."""
    steps = np.abs(np.diff(q_path, axis=0)).sum(axis=1)
    if threshold <= 0.0 or len(steps) < MIN_STEPS_FOR_JUMP:
        return None
    limit = threshold * float(steps.mean())
    over = np.flatnonzero(steps > limit)
    if not over.size:
        return None
    k = int(over[0])
    return k + 1, _Stop(
        "jump",
        f"a joint-space jump of {steps[k]:.4f} rad, more than jump_threshold {threshold:g} x "
        f"the mean step {steps.mean():.4f} rad",
    )


def _checked_prefix(
    ctx: _Context,
    settings: _Settings,
    cfg: PipelineConfig,
    q_path: np.ndarray,
    stop: _Stop | None,
) -> tuple[int, _Stop | None]:
    """How many waypoints of the march's path pass the jump test and, with
    ``avoid_collisions``, the parameterized-space and exact checks; the first failure."""
    n = len(q_path)
    jump = _jump(q_path, settings.jump_threshold)
    if jump is not None:
        n, stop = jump
    if not settings.avoid_collisions or n < 2:
        return n, stop
    dense, owner = densify(q_path[:n], cfg.shortcut_config.check_step)
    hit = ctx.margin_hit(dense)
    if hit is not None:
        k, seg, box = hit
        n = int(owner[k])
        margin = ctx.scene.robot.max_radius + ctx.scene.safety_offset
        stop = _Stop(
            "collision",
            f"{ctx.segment_label(seg)} would come within the safety margin (a_r + a_o = "
            f"{margin:.3f} m) of obstacle '{ctx.scene.expanded_obstacles.names[box]}'",
        )
    if n < 2:
        return n, stop
    result = ctx.view.check_path(q_path[:n], cfg.exact_step)
    if result.first_collision is not None:
        k = result.first_collision
        named = ctx.view.check_path(q_path[: k + 1], cfg.exact_step)
        n = k
        stop = _Stop(
            "contact",
            f"{named.link} would touch obstacle '{named.obstacle}' (exact distance "
            f"{named.min_distance:.4f} m)",
        )
    return n, stop


# -- timing, the final check and the answer ------------------------------------------------


def _finish(
    ctx: _Context,
    settings: _Settings,
    cfg: PipelineConfig,
    q_path: np.ndarray,
    progress: np.ndarray,
    targets: np.ndarray,
    stop: _Stop | None,
    clock: Callable[[], float],
    t0: float,
) -> CartesianResponse:
    """Time the prefix, exact-check its timed samples (shortening it before a contact),
    and answer."""
    robot = ctx.scene.robot
    n = len(q_path)
    trajectory: TimedTrajectory | None = None
    check = None
    shortenings = 0
    while n >= 2:
        try:
            trajectory = time_parameterize(
                robot, q_path[:n], settings.velocity_scaling, settings.acceleration_scaling,
                cfg.timing,
            )  # fmt: skip
        except TimingError as exc:
            return CartesianResponse(
                errors.PLANNING_FAILED,
                f"time parameterization of the Cartesian path failed: {exc}",
                planning_time=clock() - t0,
            )
        check = exact_check(ctx.view, trajectory, cfg.exact_step)
        if check.min_distance > 0.0:
            break
        # The timed spline touches: keep the waypoints before the contact.
        stop = _Stop(
            "contact",
            f"the timed trajectory would bring {check.link} into contact with obstacle "
            f"'{check.obstacle}' (exact check)",
        )
        q_at = trajectory.positions[int(np.searchsorted(trajectory.times, check.time))]
        trajectory, check = None, None
        shortenings += 1
        nearest = int(np.argmin(np.linalg.norm(q_path[:n] - q_at, axis=1)))
        n = 1 if shortenings >= MAX_SHORTENINGS else max(1, min(nearest, n - 1))
    if stop is None:
        fraction = 1.0
        message = ""
    else:
        fraction = min(1.0, max(0.0, float(progress[n - 1]) / max(settings.total, 1e-300)))
        message = f"stopped at {100 * fraction:.1f} % of the path: {stop.why}"
    stopped_by = "" if stop is None else stop.kind
    if trajectory is None or check is None:
        if stop is None:
            message = "the waypoints are the start pose: nothing to move"
        return CartesianResponse(
            errors.SUCCESS,
            message,
            fraction=fraction,
            stopped_by=stopped_by,
            allowed=settings.allowed,
            planning_time=clock() - t0,
        )
    deviation = _deviation(robot, settings.lines, trajectory.positions)
    if deviation > settings.pos_tol:
        return CartesianResponse(
            errors.PLANNING_FAILED,
            f"the timed trajectory leaves the line by {deviation * 1e3:.2f} mm (path "
            f"tolerance {settings.pos_tol * 1e3:.2f} mm)",
            planning_time=clock() - t0,
        )
    used, contact = _allowed_used(ctx, settings, cfg, trajectory)
    if used:
        message = "; ".join(filter(None, [message, f"allowed contacts used: {', '.join(used)}"]))
    end = robot.tcp_pose(trajectory.positions[-1])
    target = targets[n - 1]
    return CartesianResponse(
        errors.SUCCESS,
        message,
        fraction=fraction,
        stopped_by=stopped_by,
        trajectory=trajectory,
        path=JointPath(robot.joint_names, q_path[:n], PLANNER_NAME, clock() - t0),
        min_clearance=float(check.min_distance),
        allowed=settings.allowed,
        allowed_used=used,
        contact_clearance=contact,
        planning_time=clock() - t0,
        position_error=float(np.linalg.norm(end[:3, 3] - target[:3, 3])),
        orientation_error=float(rotation_angle(end[:3, :3], target[:3, :3])),
        path_deviation=deviation,
    )


def _deviation(robot: RobotModel, lines: Sequence[_Line], q: np.ndarray) -> float:
    """Largest distance (m) of the TCP at ``q (N, dof)`` from the nearest of ``lines``."""
    p = robot.tcp_pose(q)[:, :3, 3]
    best = np.full(len(p), np.inf)
    for line in lines:
        d = line.p_b - line.p_a
        denom = float(d @ d)
        s = np.zeros(len(p)) if denom < 1e-18 else np.clip((p - line.p_a) @ d / denom, 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (line.p_a + s[:, None] * d), axis=1))
    return float(best.max()) if len(p) else 0.0


def _allowed_used(
    ctx: _Context, settings: _Settings, cfg: PipelineConfig, trajectory: TimedTrajectory
) -> tuple[tuple[str, ...], float]:
    """The allowed obstacles the hand came within a_o of (``"link/obstacle"``) and the
    smallest hand-allowed distance (NaN without allowed contacts)."""
    if not settings.allowed:
        return (), math.nan
    exact, names = ctx.exact, ctx.exact.obstacle_names
    others = [link for link in exact.robot_links if link not in ctx.hand]
    used: list[str] = []
    closest = math.inf
    for name in settings.allowed:
        only = exact.allowing(exact.robot_links, [o for o in names if o != name])
        only = only.allowing(others, [name])
        result = exact_check(only, trajectory, cfg.exact_step)
        closest = min(closest, result.min_distance)
        if result.min_distance < ctx.scene.safety_offset:
            used.append(f"{result.link}/{name}")
    return tuple(used), float(closest)
