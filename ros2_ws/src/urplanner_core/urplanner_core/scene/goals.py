"""Which goal poses the planner service accepts: one rule for the service and the trainer.

The planner service refuses a goal before planning when its TCP position

- lies beyond the arm's reach (farther from joint 1's origin than the sum of the link
  lengths, plus the request's position tolerance): ``"reach"``;
- lies inside a real obstacle box: ``"obstacle"``;
- lies inside an obstacle expanded by the safety margin a_r + a_o, where no link may be:
  ``"margin"``.

A pose goal is refused as well when the goal pose alone puts a link segment in collision
(:meth:`GoalCheck.pose_refusal`): the segments rigid in the TCP frame (the hand, a held
object) sit where the goal pose puts them in every configuration that reaches it, so when
one of them overlaps an expanded obstacle, no collision-free configuration of the
parameterized space reaches the goal, and neither the learned stages nor IK + RRTConnect
(which plan in the same space) can answer it. The test is exact, not a guess: it takes the
request's tolerances off the boxes first, so a pose within tolerance of the goal is refused
only if it collides as well. It costs one slab test of a few segments.

The trainer draws its goals through the same rule (:meth:`GoalCheck.accepts`), so it never
trains toward a goal the service would refuse, and ``urplanner scene check`` reports the
share of the target region the rule accepts and why the rest is refused.

A request tests one goal: :meth:`GoalCheck.refusal` and :meth:`GoalCheck.pose_refusal`
run compiled kernels (:func:`_point_kind`, :func:`_pose_test`: ~10 µs against ~70 and
~220 µs for the same numpy arithmetic on a handful of segments and boxes, which is kept
as the batched :meth:`GoalCheck.kinds` and as the tests' reference,
:meth:`GoalCheck.pose_refusal_numpy`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from urplanner_core.geometry.slab import PARALLEL_EPS, PARALLEL_STANDIN, segment_box_overlap
from urplanner_core.scene.scene import Scene

#: Refusal kinds, in the order they are tested.
REFUSALS = ("reach", "obstacle", "margin")


@dataclass(frozen=True)
class GoalRefusal:
    """Why a goal is refused: ``kind`` (one of :data:`REFUSALS`) and a message."""

    kind: str
    message: str


class GoalCheck:
    """The service's goal acceptance rule for one scene (see the module docstring)."""

    def __init__(self, scene: Scene) -> None:
        #: Joint 1's origin (on its axis, so fixed) and an upper bound of its TCP distance.
        self.shoulder, self.reach = scene.robot.reach()
        self._real = scene.obstacles.transformed(scene.base_T_world)
        self._expanded = scene.goal_obstacles
        self._real_inv = self._real.box_T_world
        self._expanded_inv = self._expanded.box_T_world
        # The pose rule (pose_refusal): the end points rigid in the TCP frame, the segments
        # with both ends rigid and the rigid ends of the others, in the parameterized space.
        robot = scene.robot
        self._robot = robot
        self._offset = scene.safety_offset
        self._boxes = scene.reachable_obstacles
        self._boxes_inv = self._boxes.box_T_world
        fixed, tcp_p = robot.tcp_fixed_points()
        self._fixed = fixed
        self._fixed_p = tcp_p
        self._point_span = np.linalg.norm(tcp_p, axis=1)
        self._segment_span = self._point_span.reshape(-1, 2).max(axis=1)
        pad = scene.segment_pad
        self._pad = np.zeros(robot.n_segments) if pad is None else np.asarray(pad, float)
        pairs = fixed.reshape(-1, 2)
        length = np.linalg.norm(tcp_p[1::2] - tcp_p[0::2], axis=1)
        self._rigid = np.flatnonzero(pairs.all(axis=1) & (length > 1e-9))
        one = pairs.any(axis=1) & ~pairs.all(axis=1)
        self._ends = np.flatnonzero(np.repeat(one, 2) & fixed)
        # The compiled tests' inputs: writable C-contiguous copies, so that every scene's
        # arrays have the one type the kernels were compiled for.
        self._fixed_p = np.array(self._fixed_p, dtype=float)
        self._inv_rot = np.array(self._boxes_inv[:, :3, :3])
        self._inv_trans = np.array(self._boxes_inv[:, :3, 3])
        self._half = np.array(self._boxes.half_extents, dtype=float)
        self._kernel_spans = (
            np.array(self._pad, dtype=float),
            np.array(self._segment_span, dtype=float),
            np.array(self._point_span, dtype=float),
            np.array(self._rigid, dtype=np.int64),
            np.array(self._ends, dtype=np.int64),
        )
        self._shoulder = np.array(self.shoulder, dtype=float)
        self._point_boxes = tuple(
            (
                np.array(inv[:, :3, :3]),
                np.array(inv[:, :3, 3]),
                np.array(boxes.half_extents, dtype=float),
            )
            for boxes, inv in (
                (self._real, self._real_inv),
                (self._expanded, self._expanded_inv),
            )
        )

    def pose_refusal(
        self,
        base_T_goal: np.ndarray,
        position_tolerance: float = 0.0,
        orientation_tolerance: float = 0.0,
    ) -> GoalRefusal | None:
        """Why no collision-free configuration reaches the pose ``base_T_goal (4, 4)`` (base
        frame) within the tolerances (m, rad): a segment rigid in the TCP frame overlaps an
        obstacle expanded by its r_k + a_o (kind ``"pose"``), or ``None`` when none does
        (see the module docstring).

        Every point rigid in the TCP frame at ``x`` moves by at most ``position_tolerance +
        orientation_tolerance * |x|`` between the goal and a pose within tolerance of it; each
        segment's boxes shrink by that much (``|x|`` of its farther end) before the test, so
        the refusal holds for every such pose.
        """
        if self._boxes.count == 0 or not self._fixed.any():
            return None
        goal = np.asarray(base_T_goal, dtype=float)
        pad, segment_span, point_span, rigid, ends = self._kernel_spans
        kind, seg, box, overlap = _pose_test(
            self._fixed_p,
            np.array(goal[:3, :3]),
            np.array(goal[:3, 3]),
            rigid,
            ends,
            pad,
            segment_span,
            point_span,
            float(position_tolerance),
            float(orientation_tolerance),
            self._inv_rot,
            self._inv_trans,
            self._half,
        )
        if kind == 0:
            return None
        return self._pose_message(seg, box, overlap)

    def pose_refusal_numpy(
        self,
        base_T_goal: np.ndarray,
        position_tolerance: float = 0.0,
        orientation_tolerance: float = 0.0,
    ) -> GoalRefusal | None:
        """:meth:`pose_refusal` in numpy: the reference of its compiled test."""
        if self._boxes.count == 0 or not self._fixed.any():
            return None
        goal = np.asarray(base_T_goal, dtype=float)
        # Per segment: its points move at most tol_p + tol_r * (its farthest end's |x|).
        shrink = position_tolerance + orientation_tolerance * self._segment_span
        world = self._fixed_p @ goal[:3, :3].T + goal[:3, 3]
        pad = self._pad - shrink
        # A tolerance larger than a box leaves nothing to test against (never a refusal).
        testable = self._boxes.half_extents.min() + pad > 0.0
        if self._rigid.size:
            k = self._rigid[testable[self._rigid]]
            overlap = segment_box_overlap(world[2 * k], world[2 * k + 1], self._boxes, pad[k])
            if np.any(overlap > 0.0):
                seg, box = np.unravel_index(int(np.argmax(overlap)), overlap.shape)
                return self._pose_message(int(k[seg]), int(box), float(overlap[seg, box]))
        if self._ends.size:
            p = world[self._ends]
            local = np.einsum("gij,bj->bgi", self._boxes_inv[:, :3, :3], p)
            local += self._boxes_inv[None, :, :3, 3]
            reach = position_tolerance + orientation_tolerance * self._point_span[self._ends]
            end_pad = self._pad[self._ends // 2] - reach
            half = self._boxes.half_extents[None] + end_pad[:, None, None]
            inside = np.all(np.abs(local) < half, axis=2)
            if inside.any():
                end, box = np.argwhere(inside)[0]
                return self._pose_message(int(self._ends[end] // 2), int(box), 0.0)
        return None

    def _pose_message(self, seg: int, box: int, overlap: float) -> GoalRefusal:
        """The ``"pose"`` refusal of segment ``seg`` in box ``box``."""
        spec = self._robot.segments[seg]
        what = (
            f"the held object '{spec.attached}'"
            if spec.attached
            else (f"link segment {seg} ({spec.from_frame} → {spec.to_frame})")
        )
        depth = f" runs {overlap:.3f} m" if overlap > 0 else " ends"
        margin = float(self._robot.segment_radii[seg]) + self._offset
        return GoalRefusal(
            "pose",
            f"goal pose puts {what}, which is rigid in the TCP frame,{depth} inside obstacle "
            f"'{self._boxes.names[box]}' expanded by a_r + a_o = {margin:.3f} m: no "
            "collision-free configuration reaches this pose",
        )

    def kinds(self, p_goal: np.ndarray, position_tolerance: float = 0.0) -> np.ndarray:
        """Refusal index per goal position ``(B, 3)`` (base frame): ``(B,)`` int.

        ``-1`` = accepted, else the index into :data:`REFUSALS` of the first rule that
        refuses it.
        """
        p = np.atleast_2d(np.asarray(p_goal, dtype=float))
        out = np.full(len(p), -1, dtype=int)
        span = np.linalg.norm(p - self.shoulder, axis=1)
        out[span > self.reach + position_tolerance] = 0
        for index, boxes, inv in (
            (1, self._real, self._real_inv),
            (2, self._expanded, self._expanded_inv),
        ):
            if boxes.count == 0:
                continue
            local = np.einsum("gij,bj->bgi", inv[:, :3, :3], p) + inv[None, :, :3, 3]
            inside = np.all(np.abs(local) < boxes.half_extents[None], axis=2).any(axis=1)
            out[(out < 0) & inside] = index
        return out

    def accepts(self, p_goal: np.ndarray, position_tolerance: float = 0.0) -> np.ndarray:
        """``(B,)`` True where the service accepts a goal at ``p_goal (B, 3)`` (base frame)."""
        return self.kinds(p_goal, position_tolerance) < 0

    def refusal(self, p_goal: np.ndarray, position_tolerance: float = 0.0) -> GoalRefusal | None:
        """Why the goal position ``(3,)`` (base frame) is refused, or ``None``."""
        p = np.array(p_goal, dtype=float).reshape(3)
        (real_rot, real_trans, real_half), (exp_rot, exp_trans, exp_half) = self._point_boxes
        kind = _point_kind(
            p,
            self._shoulder,
            float(self.reach),
            float(position_tolerance),
            real_rot,
            real_trans,
            real_half,
            exp_rot,
            exp_trans,
            exp_half,
        )
        if kind < 0:
            return None
        if kind == 0:
            span = float(np.linalg.norm(p - self.shoulder))
            return GoalRefusal(
                "reach",
                f"goal is {span:.3f} m from the shoulder, beyond the arm's reach of "
                f"{self.reach:.3f} m: no joint configuration reaches it",
            )
        boxes, inv, what = (
            (self._real, self._real_inv, "inside obstacle")
            if kind == 1
            else (
                self._expanded,
                self._expanded_inv,
                "within the safety margin a_r + a_o of obstacle",
            )
        )
        local = inv[:, :3, :3] @ p + inv[:, :3, 3]
        hit = int(np.flatnonzero(np.all(np.abs(local) < boxes.half_extents, axis=1))[0])
        return GoalRefusal(
            REFUSALS[kind],
            f"goal position lies {what} '{boxes.names[hit]}': the TCP cannot be there "
            "without collision",
        )


def region_acceptance(
    scene: Scene, samples: int = 2000, seed: int = 0
) -> tuple[float, dict[str, float]]:
    """Share of the target region's goals the service accepts, and the refused shares by kind.

    ``samples`` positions are drawn uniformly from the region (``default_rng(seed)``).
    """
    if samples < 1:
        raise ValueError("samples must be >= 1")
    pos, rot = scene.target_region.sample(np.random.default_rng(seed), samples)
    p_base = (scene.base_T_world[:3, :3] @ pos.T).T + scene.base_T_world[:3, 3]
    kinds = GoalCheck(scene).kinds(p_base)
    refused = {name: float(np.mean(kinds == i)) for i, name in enumerate(REFUSALS)}
    return float(np.mean(kinds < 0)), refused


def pose_acceptance(
    scene: Scene,
    samples: int = 2000,
    seed: int = 0,
    position_tolerance: float = 1e-3,
    orientation_tolerance: float = 0.01,
) -> float:
    """Share of the target region's goal *poses* (positions the position rule accepts,
    orientations drawn as the trainer draws them) that the pose rule leaves reachable
    (:meth:`GoalCheck.pose_refusal` at the service's default tolerances); 1.0 when the rule
    accepts no position at all."""
    if samples < 1:
        raise ValueError("samples must be >= 1")
    pos, rot = scene.target_region.sample(np.random.default_rng(seed), samples)
    goals = scene.goal_in_base(pos, rot)
    check = GoalCheck(scene)
    accepted = goals[check.accepts(goals[:, :3, 3])]
    if not len(accepted):
        return 1.0
    free = [
        check.pose_refusal(g, position_tolerance, orientation_tolerance) is None for g in accepted
    ]
    return float(np.mean(free))


@numba.njit(cache=True, nogil=True)
def _inside(
    p: np.ndarray, rot: np.ndarray, trans: np.ndarray, half: np.ndarray, pad: float
) -> int:  # pragma: no cover - compiled; tested against the numpy rule
    """The first box whose open interior, each half extent grown by ``pad``, holds ``p``
    (``-1``: none)."""
    for g in range(half.shape[0]):
        inside = True
        for i in range(3):
            local = rot[g, i, 0] * p[0] + rot[g, i, 1] * p[1] + rot[g, i, 2] * p[2]
            if not abs(local + trans[g, i]) < half[g, i] + pad:
                inside = False
                break
        if inside:
            return g
    return -1


@numba.njit(cache=True, nogil=True)
def _point_kind(
    p: np.ndarray,
    shoulder: np.ndarray,
    reach: float,
    tolerance: float,
    real_rot: np.ndarray,
    real_trans: np.ndarray,
    real_half: np.ndarray,
    exp_rot: np.ndarray,
    exp_trans: np.ndarray,
    exp_half: np.ndarray,
) -> int:  # pragma: no cover - compiled; tested against GoalCheck.kinds
    """:meth:`GoalCheck.kinds` of one position: ``-1`` or the index into :data:`REFUSALS`."""
    d0, d1, d2 = p[0] - shoulder[0], p[1] - shoulder[1], p[2] - shoulder[2]
    if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > reach + tolerance:
        return 0
    if _inside(p, real_rot, real_trans, real_half, 0.0) >= 0:
        return 1
    if _inside(p, exp_rot, exp_trans, exp_half, 0.0) >= 0:
        return 2
    return -1


@numba.njit(cache=True, nogil=True)
def _pose_test(
    fixed_p: np.ndarray,
    rot: np.ndarray,
    pos: np.ndarray,
    rigid: np.ndarray,
    ends: np.ndarray,
    pad: np.ndarray,
    segment_span: np.ndarray,
    point_span: np.ndarray,
    position_tolerance: float,
    orientation_tolerance: float,
    inv_rot: np.ndarray,
    inv_trans: np.ndarray,
    half: np.ndarray,
) -> tuple[int, int, int, float]:  # pragma: no cover - compiled; tested against numpy
    """The pose rule of :meth:`GoalCheck.pose_refusal`: ``(0, -1, -1, 0)`` when the pose
    passes; ``(1, segment, box, overlap)`` for the rigid segment overlapping a box the
    most (the slab test of :func:`~urplanner_core.geometry.slab.segment_box_overlap`);
    ``(2, segment, box, 0)`` for the first rigid end of a half-rigid segment inside one."""
    n_points = fixed_p.shape[0]
    world = np.empty((n_points, 3))
    for k in range(n_points):
        for i in range(3):
            world[k, i] = (
                fixed_p[k, 0] * rot[i, 0] + fixed_p[k, 1] * rot[i, 1] + fixed_p[k, 2] * rot[i, 2]
            ) + pos[i]
    smallest = half.min()
    best, best_seg, best_box = 0.0, -1, -1
    start = np.empty(3)
    direction = np.empty(3)
    for r in range(rigid.shape[0]):
        k = rigid[r]
        grow = pad[k] - (position_tolerance + orientation_tolerance * segment_span[k])
        if not smallest + grow > 0.0:
            continue  # a tolerance larger than a box leaves nothing to test against
        a, b = world[2 * k], world[2 * k + 1]
        d0, d1, d2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        for g in range(half.shape[0]):
            for i in range(3):
                start[i] = (
                    inv_rot[g, i, 0] * a[0] + inv_rot[g, i, 1] * a[1] + inv_rot[g, i, 2] * a[2]
                ) + inv_trans[g, i]
                direction[i] = (
                    inv_rot[g, i, 0] * d0 + inv_rot[g, i, 1] * d1 + inv_rot[g, i, 2] * d2
                )
            lam_near, lam_far = 0.0, 1.0
            for i in range(3):
                h = half[g, i] + grow
                comp = direction[i]
                parallel = abs(comp) < PARALLEL_EPS
                inv = 1.0 / (PARALLEL_STANDIN if parallel else comp)
                lo, hi = (-h - start[i]) * inv, (h - start[i]) * inv
                near, far = min(lo, hi), max(lo, hi)
                if parallel and abs(start[i]) >= h:
                    near = np.inf
                lam_near, lam_far = max(lam_near, near), min(lam_far, far)
            overlap = max(lam_far - lam_near, 0.0) * length
            if overlap > best:
                best, best_seg, best_box = overlap, k, g
    if best_seg >= 0:
        return 1, best_seg, best_box, best
    for e in range(ends.shape[0]):
        point = ends[e]
        reach = position_tolerance + orientation_tolerance * point_span[point]
        g = _inside(world[point], inv_rot, inv_trans, half, pad[point // 2] - reach)
        if g >= 0:
            return 2, point // 2, g, 0.0
    return 0, -1, -1, 0.0
