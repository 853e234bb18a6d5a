"""Joint-path interpolation shared by the parameterized space and the exact check."""

from __future__ import annotations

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
    delta = np.diff(q_path, axis=0)
    steps = np.abs(delta).max(axis=1, initial=0.0)
    # Sub-steps per segment, then for every output configuration its segment and fraction.
    n = np.maximum(1, np.ceil(steps / max_step - 1e-12).astype(int))
    seg = np.repeat(np.arange(len(delta)), n)
    first = np.cumsum(n) - n
    frac = (np.arange(len(seg)) - np.repeat(first, n) + 1) / np.repeat(n, n)
    dense = q_path[seg] + frac[:, None] * delta[seg]
    owner = np.concatenate([np.zeros(1, dtype=int), seg + 1])
    return np.concatenate([q_path[:1], dense]), owner
