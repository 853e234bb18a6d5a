"""Joint-path interpolation shared by the parameterized space and the exact check."""

from __future__ import annotations

import math

import numba
import numpy as np


def densify(q_path: np.ndarray, max_step: float) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolate a joint path so no joint moves more than ``max_step`` rad.

    Args:
        q_path: ``(T, dof)`` waypoints.
        max_step: largest joint change between consecutive returned configurations.

    Returns:
        ``(T', dof)`` configurations and ``(T',)`` index of the original segment each one
        ends (``i`` for configurations on the way from waypoint ``i - 1`` to ``i``).
    """
    q_path = np.asarray(q_path, dtype=float)
    if q_path.ndim != 2 or len(q_path) == 0:
        raise ValueError("q_path must be (T, dof) with T >= 1")
    if max_step <= 0:
        raise ValueError("max_step must be > 0")
    # C-contiguous and writeable: numba compiles a specialization of its own for read-only
    # arrays (a timed trajectory's positions are), which a request would then compile.
    return _densify(np.require(q_path, np.float64, ("C", "W")), float(max_step))


@numba.njit(cache=True, nogil=True)
def _densify(
    q_path: np.ndarray, max_step: float
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tested vs NumPy
    """:func:`densify` in one compiled pass: segment ``i`` gets ``n_i = max(1, ceil(max |Δq|
    / max_step - 1e-12))`` configurations ``q_i + (k / n_i) Δq``, ``k = 1 … n_i`` (the same
    arithmetic as the NumPy rule it replaced, to the bit)."""
    n_seg, dof = q_path.shape[0] - 1, q_path.shape[1]
    counts = np.empty(n_seg, dtype=np.int64)
    total = 1
    for i in range(n_seg):
        step = 0.0
        for j in range(dof):
            step = max(step, abs(q_path[i + 1, j] - q_path[i, j]))
        counts[i] = max(1, math.ceil(step / max_step - 1e-12))
        total += counts[i]
    dense = np.empty((total, dof))
    owner = np.zeros(total, dtype=np.int64)
    dense[0] = q_path[0]
    row = 1
    for i in range(n_seg):
        n = counts[i]
        for k in range(1, n + 1):
            frac = k / n
            for j in range(dof):
                dense[row, j] = q_path[i, j] + frac * (q_path[i + 1, j] - q_path[i, j])
            owner[row] = i + 1
            row += 1
    return dense, owner
