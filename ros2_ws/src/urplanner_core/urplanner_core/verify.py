"""Exact verification of joint paths in a scene (pinocchio + coal, real obstacle boxes)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from urplanner_core.clearance import ClearanceResult, ExactClearance
from urplanner_core.scene.exact import exact_checker
from urplanner_core.scene.scene import Scene


def exact_clearance(scene: Scene) -> ExactClearance:
    """The exact clearance checker of a scene (cached per scene object).

    Uses the URDF collision meshes when the robot spec says ``collision: meshes``, else
    capsules around the link segments with radius a_r, plus the boxes the robot holds
    (:mod:`urplanner_core.scene.attached`); the URDF file, or the URDF text of
    a robot built from text (a ``robot_description``). The cached checker holds only the
    scene's immutable collision model (its work data is per thread), so threads share it.
    """
    return _cached(scene)


def new_exact_clearance(scene: Scene) -> ExactClearance:
    """A fresh, uncached checker of a scene (:func:`exact_clearance` builds it once;
    :func:`~urplanner_core.scene.exact.exact_checker` is where it is built)."""
    return exact_checker(scene)


_cached = lru_cache(maxsize=16)(new_exact_clearance)


def check_path(scene: Scene, q_path: np.ndarray, max_step: float = 0.02) -> ClearanceResult:
    """Exact clearance of a joint path ``(T, dof)`` against the scene's real boxes."""
    return exact_clearance(scene).check_path(np.asarray(q_path, dtype=float), max_step)
