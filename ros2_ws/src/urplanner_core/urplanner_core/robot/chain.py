"""Batched forward kinematics of a serial chain of revolute joints.

A :class:`KinematicChain` is an immutable description (joint placements, axes, the
frames we need), built either from a pinocchio model (URDF) or from a DH table. The
functions here are pure and batched: ``q: (B, dof)`` in, ``(B, F, 4, 4)`` out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True, eq=False)
class KinematicChain:
    """A serial revolute chain in the robot base frame.

    Joint ``j`` sits at ``parent_T_joint[j]`` in the frame of joint ``j - 1`` (the base
    for ``j = 0``) and rotates by ``q[j]`` about ``axes[j]`` (unit, joint frame).
    Frame ``f`` is rigidly attached to joint ``frame_joint[f]`` (``-1`` = base) at
    ``joint_T_frame[f]``.

    Attributes:
        joint_names: ``(dof,)`` names in the order of ``q``.
        parent_T_joint: ``(dof, 4, 4)`` placement of each joint in its parent joint frame.
        axes: ``(dof, 3)`` unit rotation axes in the joint frames.
        frame_names: ``(F,)`` names of the frames FK reports.
        frame_joint: ``(F,)`` index of the joint each frame hangs on (``-1`` = base).
        joint_T_frame: ``(F, 4, 4)`` frame placements in their joint frames.
    """

    joint_names: tuple[str, ...]
    parent_T_joint: np.ndarray
    axes: np.ndarray
    frame_names: tuple[str, ...]
    frame_joint: np.ndarray
    joint_T_frame: np.ndarray

    def __post_init__(self) -> None:
        dof = len(self.joint_names)
        if self.parent_T_joint.shape != (dof, 4, 4) or self.axes.shape != (dof, 3):
            raise ValueError("chain: joint placements/axes do not match the joint count")
        n_frames = len(self.frame_names)
        if self.frame_joint.shape != (n_frames,) or self.joint_T_frame.shape != (n_frames, 4, 4):
            raise ValueError("chain: frame placements do not match the frame count")
        for arr in (self.parent_T_joint, self.axes, self.frame_joint, self.joint_T_frame):
            arr.setflags(write=False)
        # Rodrigues' cross-product matrices depend only on the axes: build them once.
        x, y, z = self.axes[:, 0], self.axes[:, 1], self.axes[:, 2]
        zero = np.zeros_like(x)
        k = np.stack(
            [
                np.stack([zero, -z, y], -1),
                np.stack([z, zero, -x], -1),
                np.stack([-y, x, zero], -1),
            ],
            -2,
        )
        kk = k @ k
        k.setflags(write=False)
        kk.setflags(write=False)
        object.__setattr__(self, "_axis_k", k)
        object.__setattr__(self, "_axis_kk", kk)

    @property
    def dof(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def axis_k(self) -> np.ndarray:
        """``(dof, 3, 3)`` read-only: the cross-product matrix ``K`` of each unit axis, so
        that ``Rot(axis, q) = I + sin(q) K + (1 - cos(q)) K²`` (Rodrigues)."""
        return self._axis_k

    @property
    def axis_kk(self) -> np.ndarray:
        """``(dof, 3, 3)`` read-only: ``K²`` of each axis (see :attr:`axis_k`)."""
        return self._axis_kk

    def frame_index(self, name: str) -> int:
        """Index of frame ``name`` in :attr:`frame_names` (``KeyError`` naming it if absent)."""
        try:
            return self.frame_names.index(name)
        except ValueError:
            raise KeyError(f"frame '{name}' is not part of the kinematic chain") from None


def axis_rotations(chain: KinematicChain, angles: np.ndarray) -> np.ndarray:
    """Rodrigues rotations about the chain's fixed unit axes.

    Args:
        chain: provides the axes (and their cached cross-product matrices).
        angles: ``(B, dof)`` angles (rad).

    Returns:
        ``(B, dof, 3, 3)`` rotation matrices.
    """
    c = np.cos(angles)[..., None, None]
    s = np.sin(angles)[..., None, None]
    return np.eye(3) + s * chain.axis_k + (1.0 - c) * chain.axis_kk


def joint_frames(chain: KinematicChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations and origins of every joint frame (after its rotation) in the base frame.

    Compiled (:func:`_joint_frames_compiled`, about 10x the NumPy form's speed on the
    batches a request checks); :func:`joint_frames_numpy` is the definition it is tested
    against.

    Args:
        chain: the kinematic chain.
        q: ``(B, dof)`` joint angles (rad).

    Returns:
        ``base_R_joint (B, dof, 3, 3)`` and ``base_p_joint (B, dof, 3)``.
    """
    if q.shape[-1] != chain.dof:
        raise ValueError(f"q has {q.shape[-1]} joints, the chain has {chain.dof}")
    return _joint_frames_compiled(
        # Writeable: numba compiles read-only arrays (a trajectory's) separately.
        np.require(q, np.float64, ("C", "W")),
        np.ascontiguousarray(chain.parent_T_joint, dtype=np.float64),
        np.ascontiguousarray(chain.axis_k, dtype=np.float64),
        np.ascontiguousarray(chain.axis_kk, dtype=np.float64),
    )


def joint_frames_numpy(chain: KinematicChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`joint_frames` as NumPy array operations (its reference definition)."""
    if q.shape[-1] != chain.dof:
        raise ValueError(f"q has {q.shape[-1]} joints, the chain has {chain.dof}")
    batch = q.shape[0]
    # parent_R_joint @ Rot(axis, q) for every joint at once; the loop then chains them.
    local = chain.parent_T_joint[:, :3, :3] @ axis_rotations(chain, q)
    rot = np.empty((batch, chain.dof, 3, 3))
    pos = np.empty((batch, chain.dof, 3))
    rot[:, 0] = local[:, 0]
    pos[:, 0] = chain.parent_T_joint[0, :3, 3]
    for j in range(1, chain.dof):
        pos[:, j] = pos[:, j - 1] + rot[:, j - 1] @ chain.parent_T_joint[j, :3, 3]
        rot[:, j] = rot[:, j - 1] @ local[:, j]
    return rot, pos


@numba.njit(cache=True, nogil=True)
def _joint_frames_compiled(
    q: np.ndarray, parent_t: np.ndarray, axis_k: np.ndarray, axis_kk: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tested against NumPy
    """:func:`joint_frames_numpy`, one configuration and joint at a time."""
    batch, dof = q.shape
    rot = np.empty((batch, dof, 3, 3))
    pos = np.empty((batch, dof, 3))
    axis_rot = np.empty((3, 3))
    local = np.empty((3, 3))
    for b in range(batch):
        for jn in range(dof):
            c = math.cos(q[b, jn])
            s = math.sin(q[b, jn])
            for i in range(3):
                for j in range(3):
                    eye = 1.0 if i == j else 0.0
                    axis_rot[i, j] = eye + s * axis_k[jn, i, j] + (1.0 - c) * axis_kk[jn, i, j]
            for i in range(3):
                for j in range(3):
                    local[i, j] = (
                        parent_t[jn, i, 0] * axis_rot[0, j]
                        + parent_t[jn, i, 1] * axis_rot[1, j]
                        + parent_t[jn, i, 2] * axis_rot[2, j]
                    )
            if jn == 0:
                for i in range(3):
                    pos[b, 0, i] = parent_t[0, i, 3]
                    for j in range(3):
                        rot[b, 0, i, j] = local[i, j]
                continue
            for i in range(3):
                pos[b, jn, i] = (
                    pos[b, jn - 1, i]
                    + rot[b, jn - 1, i, 0] * parent_t[jn, 0, 3]
                    + rot[b, jn - 1, i, 1] * parent_t[jn, 1, 3]
                    + rot[b, jn - 1, i, 2] * parent_t[jn, 2, 3]
                )
                for j in range(3):
                    rot[b, jn, i, j] = (
                        rot[b, jn - 1, i, 0] * local[0, j]
                        + rot[b, jn - 1, i, 1] * local[1, j]
                        + rot[b, jn - 1, i, 2] * local[2, j]
                    )
    return rot, pos


def joint_poses(chain: KinematicChain, q: np.ndarray) -> np.ndarray:
    """Poses of every joint frame (after its rotation) in the base frame.

    Args:
        chain: the kinematic chain.
        q: ``(B, dof)`` or ``(dof,)`` joint angles (rad).

    Returns:
        ``(B, dof, 4, 4)`` ``base_T_joint`` (or ``(dof, 4, 4)`` for a single ``q``).
    """
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    qb = q[None] if single else q
    rot, pos = joint_frames(chain, qb)
    out = np.zeros((qb.shape[0], chain.dof, 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1.0
    return out[0] if single else out


def frame_poses(
    chain: KinematicChain, q: np.ndarray, frames: Sequence[int] | None = None
) -> np.ndarray:
    """Poses of the chain's frames in the base frame.

    Args:
        chain: the kinematic chain.
        q: ``(B, dof)`` or ``(dof,)`` joint angles (rad).
        frames: indices into ``chain.frame_names`` (default: all).

    Returns:
        ``(B, F, 4, 4)`` ``base_T_frame`` (``(F, 4, 4)`` for a single ``q``).
    """
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    qb = q[None] if single else q
    idx = np.arange(len(chain.frame_names)) if frames is None else np.asarray(frames, int)
    rot, pos = joint_frames(chain, qb)
    out = _frame_poses_compiled(
        rot, pos, np.ascontiguousarray(chain.frame_joint[idx], dtype=np.int64),
        np.ascontiguousarray(chain.joint_T_frame[idx], dtype=np.float64),
    )  # fmt: skip
    return out[0] if single else out


@numba.njit(cache=True, nogil=True)
def _frame_poses_compiled(
    rot: np.ndarray, pos: np.ndarray, frame_joint: np.ndarray, joint_t_frame: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled; tested against the joint poses
    """``base_T_frame (B, F, 4, 4)`` from the joint frames of :func:`joint_frames`: frame
    ``f`` is ``base_T_joint[frame_joint[f]] @ joint_T_frame[f]`` (the base for ``-1``)."""
    batch = rot.shape[0]
    n_frames = frame_joint.shape[0]
    out = np.zeros((batch, n_frames, 4, 4))
    for b in range(batch):
        for f in range(n_frames):
            j = frame_joint[f]
            for i in range(3):
                for k in range(4):
                    if j < 0:
                        value = joint_t_frame[f, i, k]
                    else:
                        value = (
                            rot[b, j, i, 0] * joint_t_frame[f, 0, k]
                            + rot[b, j, i, 1] * joint_t_frame[f, 1, k]
                            + rot[b, j, i, 2] * joint_t_frame[f, 2, k]
                        )
                        if k == 3:
                            value += pos[b, j, i]
                    out[b, f, i, k] = value
            out[b, f, 3, 3] = 1.0
    return out


def chain_from_pinocchio(
    model: object, frame_names: Sequence[str], base_frame: str | None = None
) -> KinematicChain:
    """Build a chain from a pinocchio ``Model`` whose joints are all 1-DoF revolute.

    The chain is expressed in ``base_frame`` (default: the pinocchio universe).
    """
    import pinocchio as pin

    names: list[str] = []
    placements: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    world_T_base = np.eye(4)
    if base_frame is not None:
        if not model.existFrame(base_frame):
            raise KeyError(f"frame '{base_frame}' is not in the URDF")
        base_id = model.getFrameId(base_frame)
        if model.frames[base_id].parentJoint != 0:
            raise ValueError(f"base frame '{base_frame}' must be fixed to the world")
        world_T_base = model.frames[base_id].placement.homogeneous
    base_T_world = np.linalg.inv(world_T_base)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1 or joint.nv != 1:
            raise ValueError(f"joint '{model.names[j]}' is not a 1-DoF joint")
        if model.parents[j] != j - 1:
            raise ValueError("only serial chains are supported (joints must follow one another)")
        axis = _revolute_axis(joint, pin)
        placement = model.jointPlacements[j].homogeneous
        if j == 1:
            placement = base_T_world @ placement
        names.append(model.names[j])
        placements.append(placement)
        axes.append(axis)
    frame_joint: list[int] = []
    joint_T_frame: list[np.ndarray] = []
    for name in frame_names:
        if not model.existFrame(name):
            raise KeyError(f"frame '{name}' is not in the URDF")
        frame = model.frames[model.getFrameId(name)]
        frame_joint.append(frame.parentJoint - 1)
        placement = frame.placement.homogeneous
        if frame.parentJoint == 0:
            placement = base_T_world @ placement
        joint_T_frame.append(placement)
    return KinematicChain(
        joint_names=tuple(names),
        parent_T_joint=np.array(placements),
        axes=np.array(axes),
        frame_names=tuple(frame_names),
        frame_joint=np.array(frame_joint, dtype=int),
        joint_T_frame=np.array(joint_T_frame).reshape(len(frame_names), 4, 4),
    )


def _revolute_axis(joint: object, pin: object) -> np.ndarray:
    shortname = joint.shortname()
    principal = {
        "JointModelRX": (1.0, 0, 0),
        "JointModelRY": (0, 1.0, 0),
        "JointModelRZ": (0, 0, 1.0),
    }
    if shortname in principal:
        return np.array(principal[shortname], dtype=float)
    if shortname == "JointModelRevoluteUnaligned":
        axis = np.asarray(joint.extract().axis, dtype=float).reshape(3)
        return axis / np.linalg.norm(axis)
    raise ValueError(f"unsupported joint type {shortname}: only revolute joints are modelled")


@dataclass(frozen=True)
class DHRow:
    """One row of a DH table (lengths in m, angles in rad)."""

    a: float
    alpha: float
    d: float
    theta_offset: float = 0.0


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.eye(4)
    out[1:3, 1:3] = [[c, -s], [s, c]]
    return out


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


def _trans(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def chain_from_dh(
    rows: Sequence[DHRow],
    convention: str,
    joint_names: Sequence[str],
    flange: DHRow | None = None,
    tcp_T: np.ndarray | None = None,
) -> KinematicChain:
    """Build a chain from a DH table.

    ``convention = "modified"`` is the paper's Eq. 3.1 (Craig):
    ``T_i^{i-1} = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)``.
    ``convention = "standard"``: ``T_i^{i-1} = RotZ(q_i) TransZ(d_i) TransX(a_i) RotX(alpha_i)``.
    Frames ``dh_frame_0`` (base) … ``dh_frame_n`` are reported; with a modified table
    ``flange`` adds one more fixed row (``dh_flange``), and ``tcp_T`` a TCP frame
    (``dh_tcp``) rigidly attached to the last frame.
    """
    if convention not in ("modified", "standard"):
        raise ValueError(f"DH convention must be 'modified' or 'standard', got '{convention}'")
    if len(rows) != len(joint_names):
        raise ValueError("DH table: one row per joint is required")
    dof = len(rows)
    placements = []
    frame_T = []
    if convention == "modified":
        # RotZ(q) and TransZ(d) commute, so the joint sits at RotX TransX TransZ RotZ(offset).
        for row in rows:
            placements.append(
                _rot_x(row.alpha) @ _trans(x=row.a) @ _trans(z=row.d) @ _rot_z(row.theta_offset)
            )
        frame_T = [np.eye(4)] * dof
    else:
        tail = np.eye(4)
        for row in rows:
            placements.append(tail @ _rot_z(row.theta_offset))
            tail = _trans(z=row.d) @ _trans(x=row.a) @ _rot_x(row.alpha)
            frame_T.append(tail)
    names = ["dh_frame_0"] + [f"dh_frame_{i + 1}" for i in range(dof)]
    frame_joint = [-1] + list(range(dof))
    joint_T_frame = [np.eye(4)] + list(frame_T)
    last = joint_T_frame[-1]
    if flange is not None:
        last = last @ _rot_x(flange.alpha) @ _trans(x=flange.a) @ _trans(z=flange.d)
        last = last @ _rot_z(flange.theta_offset)
        names.append("dh_flange")
        frame_joint.append(dof - 1)
        joint_T_frame.append(last)
    if tcp_T is not None:
        names.append("dh_tcp")
        frame_joint.append(dof - 1)
        joint_T_frame.append(last @ np.asarray(tcp_T, dtype=float))
    return KinematicChain(
        joint_names=tuple(joint_names),
        parent_T_joint=np.array(placements),
        axes=np.tile([0.0, 0.0, 1.0], (dof, 1)),
        frame_names=tuple(names),
        frame_joint=np.array(frame_joint, dtype=int),
        joint_T_frame=np.array(joint_T_frame),
    )
