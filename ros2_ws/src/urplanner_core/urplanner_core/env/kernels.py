"""Compiled (numba) evaluation of configurations in the parameterized space, UOAR reward.

:meth:`ReachEnv.evaluate <urplanner_core.env.reach_env.ReachEnv.evaluate>` runs once per
environment step and once per APE2 peek, with one or a few configurations. As a chain of
NumPy calls (FK, segment points, slab test, UOAR, pose errors, observation) it costs about
280 µs per call at B = 1, almost all of it per-call overhead of ~80 small array operations.
:func:`evaluate_uoar` computes the same quantities in one compiled loop over the batch
(about 12 µs at B = 1), and it releases the GIL, so the planner service's other threads keep
running. Each segment is tested against a box only where their axis-aligned bounding boxes
meet (the overlap elsewhere is 0), so many far boxes cost little.

The NumPy functions stay the definition: :mod:`urplanner_core.robot.chain` and
:meth:`RobotModel.segment_points <urplanner_core.robot.model.RobotModel.segment_points>` (FK),
:mod:`urplanner_core.geometry.slab` (Eqs. 3.5–3.8), :mod:`urplanner_core.geometry.pose`
and :mod:`urplanner_core.geometry.rewards` (Eqs. 3.9–3.10). This module repeats their
arithmetic operation by operation; ``tests/core/test_kernels.py`` checks every output against
them (to 1e-12) on random and colliding configurations of every shipped robot and scene.

Compiled code is cached next to this file (``cache=True``); the first call in a fresh
checkout compiles it (a few seconds).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from urplanner_core.geometry.boxes import Boxes
from urplanner_core.geometry.rewards import RewardConfig
from urplanner_core.geometry.slab import PARALLEL_EPS, PARALLEL_STANDIN
from urplanner_core.robot.model import RobotModel


def _arg(x: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """A per-call input as a C-contiguous, writeable array of ``dtype``: numba compiles a
    specialization of its own for read-only arrays (a trajectory's positions are read-only),
    which would then compile at a request rather than in ``warm_up``."""
    return np.require(x, dtype, ("C", "W"))


@dataclass(frozen=True)
class KernelData:
    """The robot, box and reward constants :func:`evaluate_uoar` needs, as flat arrays."""

    axis_k: np.ndarray
    axis_kk: np.ndarray
    parent_rot: np.ndarray
    parent_pos: np.ndarray
    seg_joint: np.ndarray
    seg_local: np.ndarray
    tcp_joint: int
    tcp_rot: np.ndarray
    tcp_pos: np.ndarray
    box_rot: np.ndarray
    box_trans: np.ndarray
    box_half: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    seg_pad: np.ndarray
    rewards: np.ndarray
    voids_goal: bool

    @cached_property
    def constants(self) -> tuple[object, ...]:
        """The fields in the order the compiled functions take them after their inputs
        (built once: the per-step evaluation passes them on every call)."""
        return tuple(getattr(self, f.name) for f in dataclasses.fields(self))

    @classmethod
    def of(
        cls, robot: RobotModel, boxes: Boxes, reward: RewardConfig, voids_goal: bool
    ) -> KernelData:
        """The constants of ``robot``, of (expanded) ``boxes`` and of ``reward``."""
        chain = robot.chain
        tcp_index = robot.tcp_index
        joint_T_tcp = chain.joint_T_frame[tcp_index]
        rewards = np.array(
            [
                reward.zeta,
                reward.position_scale,
                reward.orientation_scale,
                reward.position_tolerance,
                reward.orientation_tolerance,
                reward.aux_weight,
                reward.aux_position_scale,
                reward.aux_orientation_scale,
                reward.goal_bonus,
            ]
        )
        f64 = np.float64
        return cls(
            axis_k=np.ascontiguousarray(chain.axis_k, dtype=f64),
            axis_kk=np.ascontiguousarray(chain.axis_kk, dtype=f64),
            parent_rot=np.ascontiguousarray(chain.parent_T_joint[:, :3, :3], dtype=f64),
            parent_pos=np.ascontiguousarray(chain.parent_T_joint[:, :3, 3], dtype=f64),
            seg_joint=np.ascontiguousarray(robot.segment_joint, dtype=np.int64),
            seg_local=np.ascontiguousarray(robot.segment_local, dtype=f64),
            tcp_joint=int(chain.frame_joint[tcp_index] + 1),
            tcp_rot=np.ascontiguousarray(joint_T_tcp[:3, :3], dtype=f64),
            tcp_pos=np.ascontiguousarray(joint_T_tcp[:3, 3], dtype=f64),
            box_rot=np.ascontiguousarray(boxes.slab_rot, dtype=f64),
            box_trans=np.ascontiguousarray(boxes.slab_trans, dtype=f64),
            box_half=np.ascontiguousarray(boxes.slab_half, dtype=f64),
            box_lo=np.ascontiguousarray(boxes.aabb_lo, dtype=f64).reshape(-1, 3),
            box_hi=np.ascontiguousarray(boxes.aabb_hi, dtype=f64).reshape(-1, 3),
            # boxes expanded by the largest radius; each segment's own: + its pad (<= 0)
            seg_pad=np.ascontiguousarray(robot.radius_pad, dtype=f64),
            rewards=rewards,
            voids_goal=bool(voids_goal),
        )


def evaluate_uoar(
    data: KernelData, q: np.ndarray, goal: np.ndarray, collided_before: np.ndarray
) -> tuple[np.ndarray, ...]:
    """What ``ReachEnv.evaluate`` returns for the UOAR reward, compiled.

    Args:
        data: the scene's constants (:meth:`KernelData.of`).
        q: ``(B, dof)`` configurations (within the limits).
        goal: ``(4, 4)`` base_T_goal.
        collided_before: ``(B,)`` bool, the episode collided on the way to ``q``.

    Returns:
        ``obs (B, obs_dim)``, ``reward``, ``e_p``, ``e_o``, ``angle`` (each ``(B,)``),
        ``collided``, ``reached`` (``(B,)`` bool) and ``base_T_tcp (B, 4, 4)``.
    """
    return _evaluate(
        _arg(q),
        _arg(goal),
        _arg(collided_before, np.bool_),
        *data.constants,
    )


@numba.njit(cache=True, nogil=True)
def _matmul3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@numba.njit(cache=True, nogil=True)
def _fk_points(
    q: np.ndarray,
    axis_k: np.ndarray,
    axis_kk: np.ndarray,
    parent_rot: np.ndarray,
    parent_pos: np.ndarray,
    seg_joint: np.ndarray,
    seg_local: np.ndarray,
    rot: np.ndarray,
    pos: np.ndarray,
    axis_rot: np.ndarray,
    local: np.ndarray,
    pts: np.ndarray,
) -> None:
    """FK of one configuration ``q (dof,)`` into ``rot (dof + 1, 3, 3)`` / ``pos`` (the base
    at index 0, joint j at j + 1: ``chain.joint_frames``) and the segment end points into
    ``pts`` (``RobotModel.segment_points``); ``axis_rot`` and ``local`` are scratch."""
    dof = q.shape[0]
    for i in range(3):
        for j in range(3):
            rot[0, i, j] = 1.0 if i == j else 0.0
        pos[0, i] = 0.0
    for jn in range(dof):
        c = math.cos(q[jn])
        s = math.sin(q[jn])
        for i in range(3):
            for j in range(3):
                eye = 1.0 if i == j else 0.0
                axis_rot[i, j] = eye + s * axis_k[jn, i, j] + (1.0 - c) * axis_kk[jn, i, j]
        _matmul3(parent_rot[jn], axis_rot, local)
        if jn == 0:
            for i in range(3):
                pos[1, i] = parent_pos[0, i]
                for j in range(3):
                    rot[1, i, j] = local[i, j]
        else:
            for i in range(3):
                pos[jn + 1, i] = pos[jn, i] + (
                    rot[jn, i, 0] * parent_pos[jn, 0]
                    + rot[jn, i, 1] * parent_pos[jn, 1]
                    + rot[jn, i, 2] * parent_pos[jn, 2]
                )
            _matmul3(rot[jn], local, rot[jn + 1])
    for k in range(seg_joint.shape[0]):
        f = seg_joint[k]
        for i in range(3):
            pts[k, i] = (
                rot[f, i, 0] * seg_local[k, 0]
                + rot[f, i, 1] * seg_local[k, 1]
                + rot[f, i, 2] * seg_local[k, 2]
            ) + pos[f, i]


@numba.njit(cache=True, nogil=True)
def _overlap(
    pts: np.ndarray,
    box_rot: np.ndarray,
    box_trans: np.ndarray,
    box_half: np.ndarray,
    box_lo: np.ndarray,
    box_hi: np.ndarray,
    seg_pad: np.ndarray,
    stop_at_hit: bool,
) -> tuple[float, float, bool]:
    """Slab test of the segments ``pts (2S, 3)`` against the boxes: total overlap length,
    total segment length and whether any segment overlaps a box (``stop_at_hit``: return
    at the first overlap, the totals then partial)."""
    n_seg = pts.shape[0] // 2
    n_box = box_half.shape[1]
    total_overlap = 0.0
    total_length = 0.0
    hit = False
    for sg in range(n_seg):
        ps = pts[2 * sg]
        pe = pts[2 * sg + 1]
        d0, d1, d2 = pe[0] - ps[0], pe[1] - ps[1], pe[2] - ps[2]
        length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        total_length += length
        s_lo0, s_hi0 = min(ps[0], pe[0]), max(ps[0], pe[0])
        s_lo1, s_hi1 = min(ps[1], pe[1]), max(ps[1], pe[1])
        s_lo2, s_hi2 = min(ps[2], pe[2]), max(ps[2], pe[2])
        for g in range(n_box):
            # Broad phase: a segment outside the box's AABB does not overlap it.
            if (
                s_hi0 < box_lo[g, 0]
                or s_lo0 > box_hi[g, 0]
                or s_hi1 < box_lo[g, 1]
                or s_lo1 > box_hi[g, 1]
                or s_hi2 < box_lo[g, 2]
                or s_lo2 > box_hi[g, 2]
            ):
                continue
            lam_near = -np.inf
            lam_far = np.inf
            for ax in range(3):
                col = ax * n_box + g
                start = (
                    ps[0] * box_rot[0, col] + ps[1] * box_rot[1, col] + ps[2] * box_rot[2, col]
                ) + box_trans[col]
                direction = d0 * box_rot[0, col] + d1 * box_rot[1, col] + d2 * box_rot[2, col]
                half = box_half[ax, g] + seg_pad[sg]
                parallel = abs(direction) < PARALLEL_EPS
                inv = 1.0 / (PARALLEL_STANDIN if parallel else direction)
                lo = (-half - start) * inv
                hi = (half - start) * inv
                near = min(lo, hi)
                if parallel and abs(start) >= half:
                    near = np.inf
                far = max(lo, hi)
                lam_near = max(lam_near, near)
                lam_far = min(lam_far, far)
            lam_near = max(lam_near, 0.0)
            lam_far = min(lam_far, 1.0)
            overlap = max(lam_far - lam_near, 0.0) * length
            total_overlap += overlap
            if overlap > 0.0:
                hit = True
                if stop_at_hit:
                    return total_overlap, total_length, hit
    return total_overlap, total_length, hit


@numba.njit(cache=True, nogil=True)
def _evaluate(
    q: np.ndarray,
    goal: np.ndarray,
    collided_before: np.ndarray,
    axis_k: np.ndarray,
    axis_kk: np.ndarray,
    parent_rot: np.ndarray,
    parent_pos: np.ndarray,
    seg_joint: np.ndarray,
    seg_local: np.ndarray,
    tcp_joint: int,
    tcp_rot: np.ndarray,
    tcp_pos: np.ndarray,
    box_rot: np.ndarray,
    box_trans: np.ndarray,
    box_half: np.ndarray,
    box_lo: np.ndarray,
    box_hi: np.ndarray,
    seg_pad: np.ndarray,
    rewards: np.ndarray,
    voids_goal: bool,
) -> tuple[np.ndarray, ...]:
    batch, dof = q.shape
    n_pts = seg_joint.shape[0]
    zeta, pos_scale, ori_scale = rewards[0], rewards[1], rewards[2]
    pos_tol, ori_tol = rewards[3], rewards[4]
    aux_w, aux_ps, aux_os, bonus_goal = rewards[5], rewards[6], rewards[7], rewards[8]
    obs_dim = dof + 26
    obs = np.empty((batch, obs_dim))
    reward = np.empty(batch)
    e_p_out = np.empty(batch)
    e_o_out = np.empty(batch)
    angle_out = np.empty(batch)
    collided = np.zeros(batch, dtype=np.bool_)
    done_out = np.zeros(batch, dtype=np.bool_)
    tcp_out = np.zeros((batch, 4, 4))
    # Frames with the base at index 0 and joint j at j + 1 (RobotModel.segment_points).
    rot = np.empty((dof + 1, 3, 3))
    pos = np.empty((dof + 1, 3))
    axis_rot = np.empty((3, 3))
    local = np.empty((3, 3))
    pts = np.empty((n_pts, 3))
    tcp_r = np.empty((3, 3))
    tcp_p = np.empty(3)
    rel = np.empty((3, 3))
    for b in range(batch):
        # -- FK: chain.joint_frames, segment end points and TCP ------------------------
        _fk_points(
            q[b], axis_k, axis_kk, parent_rot, parent_pos, seg_joint, seg_local,
            rot, pos, axis_rot, local, pts,
        )  # fmt: skip
        _matmul3(rot[tcp_joint], tcp_rot, tcp_r)
        for i in range(3):
            tcp_p[i] = (
                rot[tcp_joint, i, 0] * tcp_pos[0]
                + rot[tcp_joint, i, 1] * tcp_pos[1]
                + rot[tcp_joint, i, 2] * tcp_pos[2]
            ) + pos[tcp_joint, i]
        # -- slab test (slab._overlap) and UOAR (slab.uoar) -----------------------------
        total_overlap, total_length, hit = _overlap(
            pts, box_rot, box_trans, box_half, box_lo, box_hi, seg_pad, False
        )
        r_obstacle = -total_overlap / total_length if total_length > 0.0 else 0.0
        # -- pose errors (pose.euler_of, pose.angle_of) --------------------------------
        dp0 = goal[0, 3] - tcp_p[0]
        dp1 = goal[1, 3] - tcp_p[1]
        dp2 = goal[2, 3] - tcp_p[2]
        e_p = math.sqrt(dp0 * dp0 + dp1 * dp1 + dp2 * dp2)
        for i in range(3):
            for j in range(3):
                rel[i, j] = (
                    goal[0, i] * tcp_r[0, j] + goal[1, i] * tcp_r[1, j] + goal[2, i] * tcp_r[2, j]
                )
        cos_beta = math.hypot(rel[0, 0], rel[1, 0])
        beta = math.atan2(-rel[2, 0], cos_beta)
        if cos_beta < 1e-9:
            alpha = math.atan2(-rel[2, 0] * rel[0, 1], rel[1, 1])
            gamma = 0.0
        else:
            alpha = math.atan2(rel[2, 1], rel[2, 2])
            gamma = math.atan2(rel[1, 0], rel[0, 0])
        e_o = abs(alpha) + abs(beta) + abs(gamma)
        cos_a = 0.5 * (rel[0, 0] + rel[1, 1] + rel[2, 2] - 1.0)
        sx = rel[2, 1] - rel[1, 2]
        sy = rel[0, 2] - rel[2, 0]
        sz = rel[1, 0] - rel[0, 1]
        sin_a = 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)
        angle = math.atan2(sin_a, min(max(cos_a, -1.0), 1.0))
        # -- reward (rewards.reached, aux_reward, Eqs. 3.9-3.10) -------------------------
        done = e_p <= pos_tol and angle <= ori_tol
        dirty = collided_before[b] or hit
        bonus = aux_w * 0.5 * (math.exp(-e_p / aux_ps) + math.exp(-e_o / aux_os))
        if done:
            bonus = bonus + bonus_goal
        if voids_goal and dirty:
            bonus = 0.0
        r_pose = -(e_p / pos_scale + e_o / ori_scale) + bonus
        reward[b] = r_pose + zeta * r_obstacle
        # -- observation (ReachEnv.evaluate's layout) ----------------------------------
        o = obs[b]
        for jn in range(dof):
            o[jn] = q[b, jn]
        for i in range(3):
            o[dof + i] = tcp_p[i]
            o[dof + 3 + i] = tcp_r[i, 0]
            o[dof + 6 + i] = tcp_r[i, 1]
            o[dof + 9 + i] = goal[i, 3]
            o[dof + 12 + i] = goal[i, 0]
            o[dof + 15 + i] = goal[i, 1]
        o[dof + 18] = dp0
        o[dof + 19] = dp1
        o[dof + 20] = dp2
        o[dof + 21] = alpha
        o[dof + 22] = beta
        o[dof + 23] = gamma
        o[dof + 24] = 1.0 if done else 0.0
        o[dof + 25] = 1.0 if dirty else 0.0
        e_p_out[b] = e_p
        e_o_out[b] = e_o
        angle_out[b] = angle
        collided[b] = hit
        done_out[b] = done
        for i in range(3):
            for j in range(3):
                tcp_out[b, i, j] = tcp_r[i, j]
            tcp_out[b, i, 3] = tcp_p[i]
        tcp_out[b, 3, 3] = 1.0
    return obs, reward, e_p_out, e_o_out, angle_out, collided, done_out, tcp_out


def _geometry(data: KernelData) -> tuple:
    """The robot and box arrays the segment kernels read, as one tuple."""
    return (
        data.axis_k, data.axis_kk, data.parent_rot, data.parent_pos, data.seg_joint,
        data.seg_local, data.box_rot, data.box_trans, data.box_half, data.box_lo,
        data.box_hi, data.seg_pad,
    )  # fmt: skip


def segments_free(
    data: KernelData, q_from: np.ndarray, q_to: np.ndarray, step: float
) -> np.ndarray:
    """``(K,)`` True where the straight joint segment ``q_from (dof,)`` → ``q_to[k]`` is
    clear of the (expanded) boxes, compiled: the configurations ``q_from + i / n (q_to[k] -
    q_from)``, ``i = 1 … n``, ``n = max(1, ceil(max |Δq| / step))``, each by the slab test
    of :func:`evaluate_uoar`, stopping at a segment's first overlap."""
    return _segments_free(
        _arg(q_from), _arg(np.atleast_2d(q_to)), float(step), _geometry(data)
    )


@numba.njit(cache=True, nogil=True)
def _scratch(dof: int, n_points: int) -> tuple:  # pragma: no cover - compiled
    """Work arrays of :func:`_segment_free`: frames, rotations, points, a configuration."""
    return (
        np.empty((dof + 1, 3, 3)), np.empty((dof + 1, 3)), np.empty((3, 3)),
        np.empty((3, 3)), np.empty((n_points, 3)), np.empty(dof),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _segments_free(
    q_from: np.ndarray, q_to: np.ndarray, step: float, geo: tuple
) -> np.ndarray:  # pragma: no cover - compiled; tested against the batched evaluation
    work = _scratch(q_from.shape[0], geo[4].shape[0])
    free = np.ones(q_to.shape[0], dtype=np.bool_)
    for k in range(q_to.shape[0]):
        free[k] = _segment_free(q_from, q_to[k], step, geo, work)
    return free


@numba.njit(cache=True, nogil=True)
def _segment_free(
    q_from: np.ndarray, q_to: np.ndarray, step: float, geo: tuple, work: tuple
) -> bool:  # pragma: no cover - compiled
    """One straight segment ``q_from → q_to`` (both ``(dof,)``), densified as in
    :func:`segments_free`; ``geo`` is :func:`_geometry`'s, ``work`` :func:`_scratch`'s."""
    axis_k, axis_kk, parent_rot, parent_pos, seg_joint, seg_local = geo[:6]
    box_rot, box_trans, box_half, box_lo, box_hi, seg_pad = geo[6:]
    rot, pos, axis_rot, local, pts, q = work
    dof = q_from.shape[0]
    widest = 0.0
    for jn in range(dof):
        widest = max(widest, abs(q_to[jn] - q_from[jn]))
    n = max(1, int(math.ceil(widest / step - 1e-12)))
    for i in range(1, n + 1):
        frac = i / n
        for jn in range(dof):
            q[jn] = q_from[jn] + frac * (q_to[jn] - q_from[jn])
        _fk_points(
            q, axis_k, axis_kk, parent_rot, parent_pos, seg_joint, seg_local,
            rot, pos, axis_rot, local, pts,
        )  # fmt: skip
        if _overlap(pts, box_rot, box_trans, box_half, box_lo, box_hi, seg_pad, True)[2]:
            return False
    return True


def greedy_shortcut_pass(
    data: KernelData, q_path: np.ndarray, coarse: float, fine: float, ends_blocked: bool = False
) -> np.ndarray:
    """The waypoint indices one greedy shortcut pass keeps
    (:func:`urplanner_core.planning.shortcut._greedy_pass_python`, its reference: the same
    segments checked in the same order, each by :func:`segments_free`'s test at ``coarse``
    or ``fine`` rad), compiled: one call instead of one per segment check. With
    ``ends_blocked`` the segment from the first to the last waypoint is known to be blocked
    (an earlier pass found it so) and is not checked again."""
    return _greedy_pass(
        _arg(q_path), float(coarse), float(fine), bool(ends_blocked), _geometry(data)
    )


@numba.njit(cache=True, nogil=True)
def _greedy_pass(
    qp: np.ndarray, coarse: float, fine: float, ends_blocked: bool, geo: tuple
) -> np.ndarray:  # pragma: no cover - compiled; tested against the Python pass
    work = _scratch(qp.shape[1], geo[4].shape[0])
    keep = np.empty(qp.shape[0], dtype=np.int64)
    keep[0] = 0
    count = 1
    i = 0
    last = qp.shape[0] - 1
    while i < last:
        lo, hi = i + 1, last
        known = ends_blocked and i == 0
        if not known and _segment_free(qp[i], qp[last], coarse, geo, work) and _segment_free(
            qp[i], qp[last], fine, geo, work
        ):
            lo = last
        while hi - lo > 1:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if _segment_free(qp[i], qp[mid], coarse, geo, work):
                    lo = mid
                else:
                    hi = mid
            if lo == i + 1 or _segment_free(qp[i], qp[lo], fine, geo, work):
                break
            hi, lo = lo, i + 1
        keep[count] = lo
        count += 1
        i = lo
    return keep[:count].copy()


@numba.njit(cache=True, nogil=True)
def _mlp(x: np.ndarray, weights: tuple, biases: tuple, last_tanh: bool) -> np.ndarray:
    """Layers ``x @ W + b`` (float32) with ReLU between them, tanh at the end with
    ``last_tanh``."""
    n_layers = len(weights)
    for li in range(n_layers):
        x = np.dot(x, weights[li]) + biases[li]
        if li == n_layers - 1:
            if last_tanh:
                x = np.tanh(x)
        else:
            x = np.maximum(x, np.float32(0.0))
    return x


#: Outcomes of :func:`actor_rollout`: ``ROLLOUT_STALLED``: its best position error was within
#: the stall radius and no step improved on it for the stall steps.
ROLLOUT_REACHED, ROLLOUT_COLLIDED, ROLLOUT_STEP_CAP, ROLLOUT_STALLED = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True)
def _stalled(
    errors: np.ndarray,
    k: int,
    best: np.ndarray,
    stall_steps: int,
    stall_radius: float,
    stall_progress: float,
) -> bool:  # pragma: no cover - compiled; tested vs Python
    """After step ``k`` (its error ``errors[k]``): track ``best = [error, step]``, the last
    step that lowered the best error by more than ``stall_progress`` (m), and say whether
    the rollout stalled (:data:`ROLLOUT_STALLED`; ``stall_steps`` 0: never)."""
    if errors[k] < best[0] - stall_progress:
        best[0], best[1] = errors[k], k
        return False
    return stall_steps > 0 and best[0] <= stall_radius and k - best[1] >= stall_steps


def actor_rollout(
    data: KernelData,
    q0: np.ndarray,
    obs0: np.ndarray,
    goal: np.ndarray,
    collided0: bool,
    max_steps: int,
    max_joint_step: float,
    q_low: np.ndarray,
    q_high: np.ndarray,
    weights: tuple[np.ndarray, ...],
    biases: tuple[np.ndarray, ...],
    stall_steps: int = 0,
    stall_radius: float = -1.0,
    stall_progress: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The μ(s) rollout of :class:`~urplanner_core.planning.learned.LearnedPlanner`, compiled.

    The same steps as ``ReachEnv.step`` with the actor's action (float32 MLP: ReLU between
    layers, tanh at the end, on the raw observation: the normalization folded into the first
    layer, as ``FrozenNets.policy`` does), until the TCP is within tolerance with no overlap
    so far, a step overlaps, or ``max_steps``.

    Args:
        data: the scene's constants.
        q0: ``(dof,)`` start (as ``ReachEnv.reset`` left it); obs0: its observation.
        goal: ``(4, 4)``; collided0: the start overlaps.
        max_steps, max_joint_step, q_low, q_high: the environment's step cap, action scale
            and joint bounds (limits less the margin).
        weights, biases: the actor's layers, float32 ``(in, out)`` / ``(out,)``.
        stall_steps, stall_radius, stall_progress: stop (:data:`ROLLOUT_STALLED`) once the
            best position error so far is within ``stall_radius`` (m) and ``stall_steps``
            steps have not lowered it by more than ``stall_progress`` (m) (``stall_steps``
            0: run to the goal, an overlap or the cap).

    Returns:
        ``waypoints (n + 1, dof)`` (start first; the overlapping step excluded),
        ``position_errors (n + 1,)`` and the outcome (``ROLLOUT_*``).
    """
    return _actor_rollout(
        _arg(q0),
        _arg(obs0),
        _arg(goal),
        bool(collided0),
        int(max_steps),
        float(max_joint_step),
        _arg(q_low),
        _arg(q_high),
        tuple(np.ascontiguousarray(w, dtype=np.float32) for w in weights),
        tuple(np.ascontiguousarray(b, dtype=np.float32) for b in biases),
        int(stall_steps),
        float(stall_radius),
        float(stall_progress),
        *data.constants,
    )


@numba.njit(cache=True, nogil=True)
def _actor_rollout(
    q0: np.ndarray,
    obs0: np.ndarray,
    goal: np.ndarray,
    collided0: bool,
    max_steps: int,
    max_joint_step: float,
    q_low: np.ndarray,
    q_high: np.ndarray,
    weights: tuple,
    biases: tuple,
    stall_steps: int,
    stall_radius: float,
    stall_progress: float,
    axis_k: np.ndarray,
    axis_kk: np.ndarray,
    parent_rot: np.ndarray,
    parent_pos: np.ndarray,
    seg_joint: np.ndarray,
    seg_local: np.ndarray,
    tcp_joint: int,
    tcp_rot: np.ndarray,
    tcp_pos: np.ndarray,
    box_rot: np.ndarray,
    box_trans: np.ndarray,
    box_half: np.ndarray,
    box_lo: np.ndarray,
    box_hi: np.ndarray,
    seg_pad: np.ndarray,
    rewards: np.ndarray,
    voids_goal: bool,
) -> tuple[np.ndarray, np.ndarray, int]:  # pragma: no cover - compiled; tested vs Python
    dof = q0.shape[0]
    path = np.empty((max_steps + 1, dof))
    errors = np.empty(max_steps + 1)
    path[0] = q0
    q = q0.copy()
    obs = obs0.copy()
    before = np.zeros(1, dtype=np.bool_)
    before[0] = collided0
    # The start's position error, from its observation (Δp after q, p_T, p_G).
    d = obs[dof + 18 : dof + 21]
    errors[0] = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    best = np.array([errors[0], 0.0])
    q_next = np.empty((1, dof))
    for k in range(max_steps):
        x = _mlp(obs.astype(np.float32), weights, biases, True)
        for j in range(dof):
            a = min(1.0, max(-1.0, np.float64(x[j])))
            q_next[0, j] = min(q_high[j], max(q_low[j], q[j] + a * max_joint_step))
        out = _evaluate(
            q_next,
            goal,
            before,
            axis_k,
            axis_kk,
            parent_rot,
            parent_pos,
            seg_joint,
            seg_local,
            tcp_joint,
            tcp_rot,
            tcp_pos,
            box_rot,
            box_trans,
            box_half,
            box_lo,
            box_hi,
            seg_pad,
            rewards,
            voids_goal,
        )
        if out[5][0]:
            return path[: k + 1], errors[: k + 1], 1
        q = q_next[0].copy()
        obs = out[0][0].copy()
        path[k + 1] = q
        errors[k + 1] = out[2][0]
        if out[6][0] and not before[0]:
            return path[: k + 2], errors[: k + 2], 0
        if _stalled(errors, k + 1, best, stall_steps, stall_radius, stall_progress):
            return path[: k + 2], errors[: k + 2], 3
    return path, errors, 2


def ape2_rollout(
    data: KernelData,
    q0: np.ndarray,
    obs0: np.ndarray,
    goal: np.ndarray,
    collided0: bool,
    max_joint_step: float,
    q_low: np.ndarray,
    q_high: np.ndarray,
    actor: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]],
    critics: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]],
    normalization: tuple[np.ndarray, np.ndarray],
    noise: np.ndarray,
    eta: float,
    horizon: int,
    shield: bool,
    stall_steps: int = 0,
    stall_radius: float = -1.0,
    stall_progress: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The APE2 rollout of :class:`~urplanner_core.planning.learned.LearnedPlanner`,
    compiled: at every step the M×N+1 candidates of Eq. 4.2 (μ(s) first, then μ(s) plus
    ``noise[step]``, clipped to [−1, 1]), each peeked ``horizon`` steps ahead (R_IR, Eq.
    4.4), scored by V_HPE = (1 − η) R_IR + η Q_LTR (Eq. 4.6, the mean of the K critics), the
    best stepped; with ``shield``, the best whose first step is free when the best overlaps
    and another candidate's is free. The same steps as the planner's Python loop with
    ``ReachEnv.peek`` / ``step`` and ``FrozenNets`` (float32 networks), until the TCP is
    within tolerance with no overlap so far, a step overlaps, or the steps of ``noise``.

    Args:
        data: the scene's constants.
        q0, obs0, goal, collided0, max_joint_step, q_low, q_high: as :func:`actor_rollout`.
        actor: the actor's folded layers (``FrozenNets.actor_folded``).
        critics: the critic layers, float32 ``(K, in, out)`` / ``(K, 1, out)``.
        normalization: the observation's offset and scale (float32), for the critics.
        noise: ``(max_steps, M·N, act_dim)`` the perturbations (σ_m already applied).
        eta, horizon, shield: η of Eq. 4.6, H of Eq. 4.4, the shield.
        stall_steps, stall_radius, stall_progress: as :func:`actor_rollout`.

    Returns:
        As :func:`actor_rollout`.
    """
    weights, biases = actor
    c_weights, c_biases = critics
    offset, scale = normalization
    return _ape2_rollout(
        _arg(q0),
        _arg(obs0),
        _arg(goal),
        bool(collided0),
        float(max_joint_step),
        _arg(q_low),
        _arg(q_high),
        tuple(np.ascontiguousarray(w, dtype=np.float32) for w in weights),
        tuple(np.ascontiguousarray(b, dtype=np.float32) for b in biases),
        # Per critic its layers: (in, out) weights, (1, out) biases.
        tuple(
            tuple(np.ascontiguousarray(w[k], dtype=np.float32) for w in c_weights)
            for k in range(len(c_weights[0]))
        ),
        tuple(
            tuple(np.ascontiguousarray(b[k], dtype=np.float32) for b in c_biases)
            for k in range(len(c_biases[0]))
        ),
        np.ascontiguousarray(offset, dtype=np.float32),
        np.ascontiguousarray(scale, dtype=np.float32),
        _arg(noise),
        float(eta),
        int(horizon),
        bool(shield),
        int(stall_steps),
        float(stall_radius),
        float(stall_progress),
        *data.constants,
    )


@numba.njit(cache=True, nogil=True)
def _ape2_rollout(
    q0: np.ndarray,
    obs0: np.ndarray,
    goal: np.ndarray,
    collided0: bool,
    max_joint_step: float,
    q_low: np.ndarray,
    q_high: np.ndarray,
    weights: tuple,
    biases: tuple,
    c_weights: tuple,
    c_biases: tuple,
    offset: np.ndarray,
    scale: np.ndarray,
    noise: np.ndarray,
    eta: float,
    horizon: int,
    shield: bool,
    stall_steps: int,
    stall_radius: float,
    stall_progress: float,
    axis_k: np.ndarray,
    axis_kk: np.ndarray,
    parent_rot: np.ndarray,
    parent_pos: np.ndarray,
    seg_joint: np.ndarray,
    seg_local: np.ndarray,
    tcp_joint: int,
    tcp_rot: np.ndarray,
    tcp_pos: np.ndarray,
    box_rot: np.ndarray,
    box_trans: np.ndarray,
    box_half: np.ndarray,
    box_lo: np.ndarray,
    box_hi: np.ndarray,
    seg_pad: np.ndarray,
    rewards: np.ndarray,
    voids_goal: bool,
) -> tuple[np.ndarray, np.ndarray, int]:  # pragma: no cover - compiled; tested vs Python
    dof = q0.shape[0]
    max_steps, n_noise, act_dim = noise.shape
    n_cand = n_noise + 1
    n_critics = len(c_weights)
    obs_dim = obs0.shape[0]
    path = np.empty((max_steps + 1, dof))
    errors = np.empty(max_steps + 1)
    path[0] = q0
    q = q0.copy()
    obs = obs0.copy()
    before = np.full(n_cand, collided0)
    d = obs[dof + 18 : dof + 21]
    errors[0] = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    best_error = np.array([errors[0], 0.0])
    actions = np.empty((n_cand, act_dim))
    q_cand = np.empty((n_cand, dof))
    q_later = np.empty((n_cand, dof))
    x = np.empty((n_cand, obs_dim + act_dim), dtype=np.float32)
    value = np.empty(n_cand)
    for k in range(max_steps):
        raw = _mlp(obs.astype(np.float32), weights, biases, True)
        for c in range(n_cand):
            for j in range(act_dim):
                a = np.float64(raw[j]) if c == 0 else np.float64(raw[j]) + noise[k, c - 1, j]
                actions[c, j] = min(1.0, max(-1.0, a))
                q_cand[c, j] = min(q_high[j], max(q_low[j], q[j] + actions[c, j] * max_joint_step))
        out = _evaluate(
            q_cand, goal, before, axis_k, axis_kk, parent_rot, parent_pos, seg_joint,
            seg_local, tcp_joint, tcp_rot, tcp_pos, box_rot, box_trans, box_half, box_lo,
            box_hi, seg_pad, rewards, voids_goal,
        )  # fmt: skip
        immediate = out[1].copy()
        if horizon > 1:
            dirty = out[5] | before
            q_later[:] = q_cand
            for _ in range(horizon - 1):
                for c in range(n_cand):
                    for j in range(dof):
                        step = q_later[c, j] + actions[c, j] * max_joint_step
                        q_later[c, j] = min(q_high[j], max(q_low[j], step))
                later = _evaluate(
                    q_later, goal, dirty, axis_k, axis_kk, parent_rot, parent_pos, seg_joint,
                    seg_local, tcp_joint, tcp_rot, tcp_pos, box_rot, box_trans, box_half,
                    box_lo, box_hi, seg_pad, rewards, voids_goal,
                )  # fmt: skip
                immediate += later[1]
                dirty = dirty | later[5]
        for c in range(n_cand):
            value[c] = (1.0 - eta) * immediate[c]
        if eta > 0.0:
            state = ((obs.astype(np.float32) - offset) / scale).astype(np.float32)
            for c in range(n_cand):
                for i in range(obs_dim):
                    x[c, i] = state[i]
                for j in range(act_dim):
                    x[c, obs_dim + j] = np.float32(actions[c, j])
            q_sum = np.zeros(n_cand)
            for kc in range(n_critics):
                h = _mlp(x, c_weights[kc], c_biases[kc], False)
                for c in range(n_cand):
                    q_sum[c] += np.float64(h[c, 0])
            for c in range(n_cand):
                value[c] = value[c] + eta * (q_sum[c] / n_critics)
        best = int(np.argmax(value))
        hit = out[5]
        if shield and hit[best] and not hit.all():
            # np.argmax(np.where(hit, -inf, value)): the first of the free maxima.
            top, pick = -np.inf, -1
            for c in range(n_cand):
                v = -np.inf if hit[c] else value[c]
                if pick < 0 or v > top:
                    top, pick = v, c
            best = pick
        if hit[best]:
            return path[: k + 1], errors[: k + 1], 1
        q = q_cand[best].copy()
        obs = out[0][best].copy()
        path[k + 1] = q
        errors[k + 1] = out[2][best]
        if out[6][best] and not collided0:
            return path[: k + 2], errors[: k + 2], 0
        if _stalled(errors, k + 1, best_error, stall_steps, stall_radius, stall_progress):
            return path[: k + 2], errors[: k + 2], 3
    return path, errors, 2


#: Why :func:`servo_steps` stopped: before a step that is not a plain descent step (the
#: Python servo takes that one), or after the last allowed step.
SERVO_HANDS_BACK, SERVO_ITERS_SPENT = 0, 1


def servo_steps(
    data: KernelData,
    axes: np.ndarray,
    q: np.ndarray,
    goal: np.ndarray,
    limits: np.ndarray,
    settings: np.ndarray,
    progress: np.ndarray,
    out: np.ndarray,
) -> tuple[int, int]:
    """The terminal stage's plain servo steps
    (:func:`urplanner_core.planning.terminal.terminal_stage`, its definition), compiled.

    From ``q (dof,)``, steps that the Python loop would take without a branch of its own:
    the pose error (position, rotation vector) toward ``goal (4, 4)``, the damped,
    clamped least-squares step on the weighted error halved until it lowers the error, the
    step's joint line free of the boxes at the check step. It stops *before* a step that
    would take another branch (the aimed tolerance reached, the stall stop, no descent, a
    blocked step, a rotation within 1e-3 rad of π) and hands that step back to the Python
    loop, with its state as before the step.

    Args:
        data: the scene's constants (``SegmentChecker``'s).
        axes: ``(dof, 3)`` the chain's joint axes.
        limits: ``(2, dof)`` the servo's joint bounds (``lo``, ``hi``).
        settings: ``[damping², step_limit, aim_pos, aim_rot, check_step, stall_steps,
            orientation_weight, max_steps]``.
        progress: ``[best, since_best]``, updated in place as the Python loop keeps them.
        out: ``(max_steps, dof)``; the steps taken are its first rows.

    Returns:
        ``(steps taken, SERVO_HANDS_BACK or SERVO_ITERS_SPENT)``.
    """
    return _servo(
        _arg(q), _arg(goal), _arg(axes), _arg(limits), _arg(settings), progress, out,
        data.tcp_joint, data.tcp_rot, data.tcp_pos, _geometry(data),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _servo_errors(
    q: np.ndarray,
    goal: np.ndarray,
    tcp_joint: int,
    tcp_rot: np.ndarray,
    tcp_pos: np.ndarray,
    geo: tuple,
    work: tuple,
    err: np.ndarray,
    tcp_p: np.ndarray,
) -> bool:  # pragma: no cover - compiled; tested against the Python servo
    """FK of ``q`` into ``work``'s frames, the pose error into ``err (6,)`` (``goal −
    tcp``, rotation vector of ``R_goal R_tcpᵀ``) and the TCP position into ``tcp_p``;
    False where the rotation is within 1e-3 rad of π (the Python path's other branch)."""
    rot, pos, axis_rot, local, pts = work[0], work[1], work[2], work[3], work[4]
    _fk_points(q, geo[0], geo[1], geo[2], geo[3], geo[4], geo[5], rot, pos, axis_rot, local, pts)
    tcp_r = np.empty((3, 3))
    _matmul3(rot[tcp_joint], tcp_rot, tcp_r)
    for i in range(3):
        tcp_p[i] = (
            rot[tcp_joint, i, 0] * tcp_pos[0]
            + rot[tcp_joint, i, 1] * tcp_pos[1]
            + rot[tcp_joint, i, 2] * tcp_pos[2]
        ) + pos[tcp_joint, i]
        err[i] = goal[i, 3] - tcp_p[i]
    r = np.empty((3, 3))  # R_goal @ R_tcpᵀ
    for i in range(3):
        for j in range(3):
            r[i, j] = (
                goal[i, 0] * tcp_r[j, 0] + goal[i, 1] * tcp_r[j, 1] + goal[i, 2] * tcp_r[j, 2]
            )
    wx, wy, wz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    sin = 0.5 * math.sqrt(wx * wx + wy * wy + wz * wz)
    angle = math.atan2(sin, min(1.0, max(-1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0))))
    if angle >= math.pi - 1e-3:
        return False
    factor = 0.5 + angle * angle / 12.0 if angle < 1e-4 else angle / (2.0 * math.sin(angle))
    err[3], err[4], err[5] = factor * wx, factor * wy, factor * wz
    return True


@numba.njit(cache=True, nogil=True)
def _servo(
    q0: np.ndarray,
    goal: np.ndarray,
    axes: np.ndarray,
    limits: np.ndarray,
    settings: np.ndarray,
    progress: np.ndarray,
    out: np.ndarray,
    tcp_joint: int,
    tcp_rot: np.ndarray,
    tcp_pos: np.ndarray,
    geo: tuple,
) -> tuple[int, int]:  # pragma: no cover - compiled; tested against the Python servo
    damping2, step_limit, aim_pos, aim_rot = settings[0], settings[1], settings[2], settings[3]
    check_step, stall_steps, w_rot = settings[4], int(settings[5]), settings[6]
    max_steps = int(settings[7])
    dof = q0.shape[0]
    work = _scratch(dof, geo[4].shape[0])
    seg_work = _scratch(dof, geo[4].shape[0])
    weight = np.array([1.0, 1.0, 1.0, w_rot, w_rot, w_rot])
    q = q0.copy()
    err = np.empty(6)
    tcp_p = np.empty(3)
    err_new = np.empty(6)
    tcp_new = np.empty(3)
    if not _servo_errors(q, goal, tcp_joint, tcp_rot, tcp_pos, geo, work, err, tcp_p):
        return 0, SERVO_HANDS_BACK
    jac = np.empty((6, dof))
    eye = np.eye(6) * damping2
    low = np.empty(dof)
    high = np.empty(dof)
    q_new = np.empty(dof)
    best, since_best = progress[0], int(progress[1])
    for n in range(max_steps):
        pos_err = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        rot_err = math.sqrt(err[3] ** 2 + err[4] ** 2 + err[5] ** 2)
        if pos_err <= aim_pos and rot_err <= aim_rot:
            return n, SERVO_HANDS_BACK
        e_w = err * weight
        cost = float(e_w @ e_w)
        new_best, new_since = best, since_best
        if cost < 0.9 * best:
            new_best, new_since = cost, 0
        else:
            new_since += 1
            if stall_steps > 0 and new_since >= stall_steps:
                return n, SERVO_HANDS_BACK
        # The weighted geometric Jacobian at q (ik.geometric_jacobian): joint j's axis in
        # the base frame, and its cross product with the arm from the joint to the TCP.
        rot, pos = work[0], work[1]
        for j in range(dof):
            r = rot[j + 1]
            a0 = r[0, 0] * axes[j, 0] + r[0, 1] * axes[j, 1] + r[0, 2] * axes[j, 2]
            a1 = r[1, 0] * axes[j, 0] + r[1, 1] * axes[j, 1] + r[1, 2] * axes[j, 2]
            a2 = r[2, 0] * axes[j, 0] + r[2, 1] * axes[j, 1] + r[2, 2] * axes[j, 2]
            d0 = tcp_p[0] - pos[j + 1, 0]
            d1 = tcp_p[1] - pos[j + 1, 1]
            d2 = tcp_p[2] - pos[j + 1, 2]
            jac[0, j] = a1 * d2 - a2 * d1
            jac[1, j] = a2 * d0 - a0 * d2
            jac[2, j] = a0 * d1 - a1 * d0
            jac[3, j], jac[4, j], jac[5, j] = a0 * w_rot, a1 * w_rot, a2 * w_rot
        for j in range(dof):
            low[j] = min(limits[0, j], q[j])
            high[j] = max(limits[1, j], q[j])
        dq = _servo_clamped_step(jac, e_w, q, low, high, eye, step_limit)
        accepted = False
        for _ in range(10):
            for j in range(dof):
                q_new[j] = min(max(q[j] + dq[j], low[j]), high[j])
            if not _servo_errors(
                q_new, goal, tcp_joint, tcp_rot, tcp_pos, geo, seg_work, err_new, tcp_new
            ):
                return n, SERVO_HANDS_BACK
            e_new = err_new * weight
            if float(e_new @ e_new) < cost:
                accepted = True
                break
            dq = 0.5 * dq
        if not accepted or not _segment_free(q, q_new, check_step, geo, seg_work):
            return n, SERVO_HANDS_BACK
        # A plain step: taken, with the bookkeeping of the step it was.
        best, since_best = new_best, new_since
        progress[0], progress[1] = best, since_best
        q[:] = q_new
        err[:] = err_new
        if not _servo_errors(q, goal, tcp_joint, tcp_rot, tcp_pos, geo, work, err, tcp_p):
            out[n] = q
            return n + 1, SERVO_HANDS_BACK
        out[n] = q
    return max_steps, SERVO_ITERS_SPENT


@numba.njit(cache=True, nogil=True)
def _servo_clamped_step(
    jac: np.ndarray,
    e_w: np.ndarray,
    q: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    eye: np.ndarray,
    step_limit: float,
) -> np.ndarray:  # pragma: no cover - compiled; terminal._clamped_step is its definition
    dof = q.shape[0]
    free = np.ones(dof, dtype=np.bool_)
    j_free = np.empty_like(jac)
    dq = np.zeros(dof)
    for _ in range(dof):
        for j in range(dof):
            f = 1.0 if free[j] else 0.0
            for i in range(6):
                j_free[i, j] = jac[i, j] * f
        x = np.linalg.solve(j_free @ j_free.T + eye, e_w)
        dq = j_free.T @ x
        any_blocked = False
        for j in range(dof):
            blocked = (q[j] <= low[j] + 1e-9 and dq[j] < 0) or (
                q[j] >= high[j] - 1e-9 and dq[j] > 0
            )
            if blocked and free[j]:
                any_blocked = True
                free[j] = False
        if not any_blocked:
            break
    peak = 0.0
    for j in range(dof):
        peak = max(peak, abs(dq[j]))
    dq = dq / max(1.0, peak / step_limit)
    fraction = np.inf
    for j in range(dof):
        if dq[j] > 0:
            fraction = min(fraction, (high[j] - q[j]) / dq[j])
        elif dq[j] < 0:
            fraction = min(fraction, (low[j] - q[j]) / dq[j])
    return dq * min(1.0, fraction)
