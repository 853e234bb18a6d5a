"""Oriented bounding boxes of the parameterized task space (paper Sec. III-A).

A :class:`Boxes` is an immutable description of ``G`` oriented boxes, each centred at the
origin of its own frame. The paper writes the boxes as AABBs; allowing an orientation costs
nothing here because the slab test of Eqs. 3.5-3.7 runs in each box's own frame anyway
(the paper's ``T_0^Box``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

_UNIT_QUAT_TOL = 1e-6
_RIGID_TOL = 1e-6


def quat_xyzw_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices from unit quaternions in ROS order.

    quat_xyzw: (..., 4) as (x, y, z, w); normalised here, so it must be non-zero.
    Returns (..., 3, 3).
    """
    q = np.asarray(quat_xyzw, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[..., 0, 1] = 2.0 * (x * y - z * w)
    rot[..., 0, 2] = 2.0 * (x * z + y * w)
    rot[..., 1, 0] = 2.0 * (x * y + z * w)
    rot[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rot[..., 1, 2] = 2.0 * (y * z - x * w)
    rot[..., 2, 0] = 2.0 * (x * z - y * w)
    rot[..., 2, 1] = 2.0 * (y * z + x * w)
    rot[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return rot


def matrix_to_quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) from rotation matrices, with w >= 0.

    rot: (..., 3, 3). Returns (..., 4). Shepperd's method: each matrix uses the branch with
    the largest pivot, so the result is accurate for every rotation angle.
    """
    m = np.asarray(rot, dtype=float)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    pivots = np.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        axis=-1,
    )
    # The pivots sum to 4, so the chosen one is >= 1; the clamp only silences the others.
    s = 2.0 * np.sqrt(np.maximum(pivots, 1e-12))
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, f = m01 + m10, m02 + m20, m12 + m21
    s0, s1, s2, s3 = s[..., 0], s[..., 1], s[..., 2], s[..., 3]
    candidates = np.stack(
        [
            np.stack([a / s0, b / s0, c / s0, s0 / 4.0], axis=-1),
            np.stack([s1 / 4.0, d / s1, e / s1, a / s1], axis=-1),
            np.stack([d / s2, s2 / 4.0, f / s2, b / s2], axis=-1),
            np.stack([e / s3, f / s3, s3 / 4.0, c / s3], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(pivots, axis=-1)[..., None, None]
    quat = np.take_along_axis(candidates, best, axis=-2)[..., 0, :]
    quat = np.where(quat[..., 3:4] < 0.0, -quat, quat)
    return quat / np.linalg.norm(quat, axis=-1, keepdims=True)


def _invert_rigid(a_T_b: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms. a_T_b: (..., 4, 4). Returns b_T_a: (..., 4, 4)."""
    rot_t = np.swapaxes(a_T_b[..., :3, :3], -1, -2)
    b_T_a = np.zeros_like(a_T_b)
    b_T_a[..., :3, :3] = rot_t
    b_T_a[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, a_T_b[..., :3, 3])
    b_T_a[..., 3, 3] = 1.0
    return b_T_a


def _check_rigid(a_T_b: np.ndarray, what: str) -> None:
    rot = a_T_b[..., :3, :3]
    gram = np.einsum("...ki,...kj->...ij", rot, rot)
    if not np.allclose(gram, np.eye(3), atol=_RIGID_TOL) or not np.allclose(
        np.linalg.det(rot), 1.0, atol=_RIGID_TOL
    ):
        raise ValueError(f"{what}: rotation part is not a proper rotation")
    if not np.allclose(a_T_b[..., 3, :], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{what}: last row must be [0, 0, 0, 1]")


def _first_not_rigid(a_T_b: np.ndarray) -> int | None:
    """Index of the first transform of ``(G, 4, 4)`` that :func:`_check_rigid` refuses
    (vectorized: a scene of 100k boxes validates in milliseconds), else ``None``."""
    rot = a_T_b[:, :3, :3]
    gram = np.einsum("gki,gkj->gij", rot, rot)
    ok = np.isclose(gram, np.eye(3), atol=_RIGID_TOL).all(axis=(1, 2))
    ok &= np.isclose(np.linalg.det(rot), 1.0, atol=_RIGID_TOL)
    ok &= np.isclose(a_T_b[:, 3, :], [0.0, 0.0, 0.0, 1.0]).all(axis=1)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if bad.size else None


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Boxes:
    """G oriented boxes, immutable; equality is identity (the fields are arrays).

    names: (G,) one label per box, used in error messages and by callers.
    world_T_box: (G, 4, 4) box frame -> world frame; the box is centred at its frame origin.
    half_extents: (G, 3) half side lengths along the box axes, all > 0.
    """

    names: tuple[str, ...]
    world_T_box: np.ndarray
    half_extents: np.ndarray
    _box_T_world: np.ndarray = field(init=False, repr=False)
    # Slab-test layout, built once: p @ _slab_rot + _slab_trans gives box-frame coordinates
    # as (..., 3 * G) with index axis * G + box, so reshaping to (..., 3, G) needs no copy.
    _slab_rot: np.ndarray = field(init=False, repr=False)
    _slab_trans: np.ndarray = field(init=False, repr=False)
    _slab_half: np.ndarray = field(init=False, repr=False)
    _aabb_lo: np.ndarray = field(init=False, repr=False)
    _aabb_hi: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        world_T_box = np.asarray(self.world_T_box, dtype=float)
        half = np.asarray(self.half_extents, dtype=float)
        count = len(names)
        if world_T_box.shape != (count, 4, 4):
            raise ValueError(f"world_T_box must be ({count}, 4, 4), got {world_T_box.shape}")
        if half.shape != (count, 3):
            raise ValueError(f"half_extents must be ({count}, 3), got {half.shape}")
        finite = np.isfinite(world_T_box).all(axis=(1, 2)) & np.isfinite(half).all(axis=1)
        positive = (half > 0.0).all(axis=1)
        bad = np.flatnonzero(~(finite & positive))
        if bad.size:
            g = int(bad[0])
            if not finite[g]:
                raise ValueError(f"box {names[g]!r}: pose and extents must be finite")
            raise ValueError(f"box {names[g]!r}: half extents must be > 0, got {half[g]}")
        g = _first_not_rigid(world_T_box) if count else None
        if g is not None:
            _check_rigid(world_T_box[g], f"box {names[g]!r}")  # raises with the reason
        box_T_world = _invert_rigid(world_T_box)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "world_T_box", _readonly(world_T_box))
        object.__setattr__(self, "half_extents", _readonly(half))
        object.__setattr__(self, "_box_T_world", _readonly(box_T_world))
        slab_rot = world_T_box[:, :3, :3].transpose(1, 2, 0).reshape(3, 3 * count)
        slab_trans = box_T_world[:, :3, 3].T.reshape(3 * count)
        object.__setattr__(self, "_slab_rot", _readonly(slab_rot))
        object.__setattr__(self, "_slab_trans", _readonly(slab_trans))
        object.__setattr__(self, "_slab_half", _readonly(half.T))
        # World-frame AABB of each box, for the slab test's broad phase.
        reach = np.abs(world_T_box[:, :3, :3]) @ half[:, :, None]
        centre = world_T_box[:, :3, 3]
        object.__setattr__(self, "_aabb_lo", _readonly(centre - reach[:, :, 0]))
        object.__setattr__(self, "_aabb_hi", _readonly(centre + reach[:, :, 0]))

    @property
    def box_T_world(self) -> np.ndarray:
        """(G, 4, 4) world frame -> box frame (the paper's T_0^Box), computed once."""
        return self._box_T_world

    @property
    def slab_rot(self) -> np.ndarray:
        """(3, 3 G) read-only: ``p @ slab_rot + slab_trans`` maps world points ``p (..., 3)``
        to box-frame coordinates ``(..., 3 G)``, column ``axis * G + box`` (the slab test's
        layout: reshaping to ``(..., 3, G)`` needs no copy)."""
        return self._slab_rot

    @property
    def slab_trans(self) -> np.ndarray:
        """(3 G,) read-only: the translation of :attr:`slab_rot`'s map, same column order."""
        return self._slab_trans

    @property
    def slab_half(self) -> np.ndarray:
        """(3, G) read-only: the half extents, axis first (``half_extents.T``)."""
        return self._slab_half

    @property
    def aabb_lo(self) -> np.ndarray:
        """(G, 3) read-only: lower corner of each box's world-frame axis-aligned bounds."""
        return self._aabb_lo

    @property
    def aabb_hi(self) -> np.ndarray:
        """(G, 3) read-only: upper corner of each box's world-frame axis-aligned bounds."""
        return self._aabb_hi

    @property
    def count(self) -> int:
        """Number of boxes G."""
        return len(self.names)

    @classmethod
    def empty(cls) -> Boxes:
        """A scene without obstacles (G = 0)."""
        return cls((), np.zeros((0, 4, 4)), np.zeros((0, 3)))

    @classmethod
    def from_center_size(
        cls,
        names: Sequence[str],
        centers: np.ndarray,
        sizes: np.ndarray,
        quats_xyzw: np.ndarray | None = None,
    ) -> Boxes:
        """Boxes from centres, full side lengths and orientations.

        names: (G,); centers: (G, 3) world; sizes: (G, 3) full extents, > 0;
        quats_xyzw: (G, 4) unit quaternions (x, y, z, w) world <- box, or None for identity.
        """
        names = tuple(names)
        count = len(names)
        centers = np.asarray(centers, dtype=float).reshape(-1, 3) if count else np.zeros((0, 3))
        sizes = np.asarray(sizes, dtype=float).reshape(-1, 3) if count else np.zeros((0, 3))
        if centers.shape != (count, 3):
            raise ValueError(f"centers must be ({count}, 3), got {centers.shape}")
        if sizes.shape != (count, 3):
            raise ValueError(f"sizes must be ({count}, 3), got {sizes.shape}")
        if quats_xyzw is None:
            quats = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
        else:
            quats = np.asarray(quats_xyzw, dtype=float).reshape(-1, 4)
            if quats.shape != (count, 4):
                raise ValueError(f"quats_xyzw must be ({count}, 4), got {quats.shape}")
        for g, name in enumerate(names):
            if np.any(~np.isfinite(sizes[g])) or np.any(sizes[g] <= 0.0):
                raise ValueError(f"box {name!r}: sizes must be finite and > 0, got {sizes[g]}")
            norm = np.linalg.norm(quats[g])
            if not abs(norm - 1.0) <= _UNIT_QUAT_TOL:
                raise ValueError(f"box {name!r}: quaternion norm is {norm}, expected 1")
        world_T_box = np.tile(np.eye(4), (count, 1, 1))
        if count:
            world_T_box[:, :3, :3] = quat_xyzw_to_matrix(quats)
        world_T_box[:, :3, 3] = centers
        return cls(names, world_T_box, sizes / 2.0)

    def expanded(self, margin: float) -> Boxes:
        """The same boxes with every half extent grown by ``margin`` (m).

        The paper expands each obstacle box by the link radius a_r plus the safety offset a_o,
        so ``margin = a_r + a_o``. Growing the half extents gives a box, not the exact
        Minkowski sum (which has rounded edges); it is conservative by up to
        (sqrt(3) - 1) * margin at the corners, as in the paper.
        """
        return Boxes(self.names, self.world_T_box, self.half_extents + float(margin))

    def transformed(self, world_T_base: np.ndarray) -> Boxes:
        """Re-express boxes given in frame ``base`` in frame ``world``.

        world_T_base: (4, 4) rigid. The result has world_T_box = world_T_base @ base_T_box,
        where base_T_box is this object's ``world_T_box``. Pass the inverse to go the other way.
        """
        world_T_base = np.asarray(world_T_base, dtype=float)
        if world_T_base.shape != (4, 4):
            raise ValueError(f"world_T_base must be (4, 4), got {world_T_base.shape}")
        _check_rigid(world_T_base, "world_T_base")
        return Boxes(self.names, world_T_base @ self.world_T_box, self.half_extents)
