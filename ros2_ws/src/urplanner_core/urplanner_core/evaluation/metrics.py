"""Planner metrics of Sec. VII-C, one definition used by the harness, tests and service.

Per trial: success (goal reached within the scene's tolerances AND the exact check against
the real boxes finds no contact), generation cost GC (s), TCP trajectory length TL (m),
exact minimum distance MD (cm), joint-space length. Per planner: success rate SR, GC over
all trials (a failure costs the time it took, e.g. the whole budget), and TL / MD / joint
length over successful trials only, as in Table 7.7. The score of Fig. 7.5 is
:func:`paper_score`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning.interface import PlanResult
from urplanner_core.scene.scene import Scene
from urplanner_core.verify import check_path

#: Densification (rad per joint) of the TCP length and of the exact check.
TCP_STEP = 0.01
EXACT_STEP = 0.02


@dataclass(frozen=True)
class TrialMetrics:
    """Metrics of one planning query.

    Attributes:
        success: ``reached`` and ``collision_free``.
        reached: final TCP within the scene's position and orientation tolerances.
        collision_free: exact minimum distance to the real boxes > 0.
        generation_cost: wall time of the query (s), failures included.
        trajectory_length: TCP path length (m) of the densified path; NaN without a path.
        min_distance_cm: exact minimum robot–obstacle distance (cm); NaN without a path.
        joint_length: joint-space length (rad); NaN without a path.
        position_error: final TCP position error (m); NaN without a path.
        orientation_error: final geodesic orientation error (rad); NaN without a path.
        message: the planner's message, or why the path failed the check.
    """

    success: bool
    reached: bool
    collision_free: bool
    generation_cost: float
    trajectory_length: float
    min_distance_cm: float
    joint_length: float
    position_error: float
    orientation_error: float
    message: str


def evaluate_trial(scene: Scene, result: PlanResult, base_T_goal: np.ndarray) -> TrialMetrics:
    """Metrics of ``result`` for the TCP goal ``base_T_goal (4, 4)`` in ``scene``."""
    nan = math.nan
    if result.path is None:
        return TrialMetrics(
            False, False, False, result.planning_time, nan, nan, nan, nan, nan, result.message
        )
    path = result.path
    tcp = scene.robot.tcp_pose(path.end)
    pos_err = float(np.linalg.norm(tcp[:3, 3] - base_T_goal[:3, 3]))
    rot_err = float(rotation_angle(tcp[:3, :3], base_T_goal[:3, :3]))
    reached = pos_err <= scene.position_tolerance and rot_err <= scene.orientation_tolerance
    exact = check_path(scene, path.positions, EXACT_STEP)
    free = exact.min_distance > 0.0
    message = result.message
    if not reached:
        message = f"goal missed by {pos_err:.4f} m / {rot_err:.4f} rad"
    elif not free:
        message = f"exact check: {exact.link} hits {exact.obstacle}"
    return TrialMetrics(
        success=reached and free,
        reached=reached,
        collision_free=free,
        generation_cost=result.planning_time,
        trajectory_length=path.tcp_length(scene, TCP_STEP),
        min_distance_cm=100.0 * exact.min_distance,
        joint_length=path.joint_length(),
        position_error=pos_err,
        orientation_error=rot_err,
        message=message,
    )


@dataclass(frozen=True)
class Stat:
    """``mean``, ``min``, ``max`` of a sample; NaN for an empty one."""

    mean: float
    min: float
    max: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        """Statistics of ``values``."""
        v = np.asarray(values, dtype=float)
        if v.size == 0:
            return cls(math.nan, math.nan, math.nan)
        return cls(float(v.mean()), float(v.min()), float(v.max()))


@dataclass(frozen=True)
class PlannerSummary:
    """One row of Table 7.7.

    Attributes:
        planner: planner name.
        trials: number of queries.
        success_rate: fraction of successful trials, in [0, 1].
        generation_cost: GC over all trials (s).
        trajectory_length, min_distance_cm, joint_length: over successful trials.
        training_cost_s: TC (s); ``None`` when unknown.
        ik_free, platform_agnostic: the planner's properties.
    """

    planner: str
    trials: int
    success_rate: float
    generation_cost: Stat
    trajectory_length: Stat
    min_distance_cm: Stat
    joint_length: Stat
    training_cost_s: float | None
    ik_free: bool
    platform_agnostic: bool


def summarize(
    planner: str,
    trials: Sequence[TrialMetrics],
    training_cost_s: float | None = None,
    ik_free: bool = False,
    platform_agnostic: bool = False,
) -> PlannerSummary:
    """Aggregate one planner's trials (successful ones only for TL, MD, joint length)."""
    if not trials:
        raise ValueError(f"summarize: no trials for planner '{planner}'")
    ok = [t for t in trials if t.success]
    return PlannerSummary(
        planner=planner,
        trials=len(trials),
        success_rate=len(ok) / len(trials),
        generation_cost=Stat.of([t.generation_cost for t in trials]),
        trajectory_length=Stat.of([t.trajectory_length for t in ok]),
        min_distance_cm=Stat.of([t.min_distance_cm for t in ok]),
        joint_length=Stat.of([t.joint_length for t in ok]),
        training_cost_s=training_cost_s,
        ik_free=ik_free,
        platform_agnostic=platform_agnostic,
    )


@dataclass(frozen=True)
class ScoreInputs:
    """The Table 7.7 quantities the score combines (means; SR as a fraction)."""

    training_cost: float
    generation_cost: float
    success_rate: float
    trajectory_length: float
    min_distance: float

    @classmethod
    def of(cls, s: PlannerSummary) -> ScoreInputs:
        """From a summary; an unknown training cost counts as 0."""
        return cls(
            s.training_cost_s or 0.0,
            s.generation_cost.mean,
            s.success_rate,
            s.trajectory_length.mean,
            s.min_distance_cm.mean,
        )


#: Criteria of Table 7.7's score; Table 7.8.2 scores ``("sr", "tl", "md")`` only.
ALL_CRITERIA = ("tc", "gc", "sr", "tl", "md")


def _minmax(x: np.ndarray, constant: float) -> np.ndarray:
    """Min-max normalization over the finite entries; NaN stays NaN; a constant column
    maps to ``constant``."""
    finite = np.isfinite(x)
    if not finite.any():
        return np.full_like(x, np.nan)
    lo, hi = x[finite].min(), x[finite].max()
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return np.where(finite, constant, np.nan)
    return (x - lo) / (hi - lo)


def paper_score(rows: Sequence[ScoreInputs], criteria: Sequence[str] = ALL_CRITERIA) -> np.ndarray:
    """The overall score of Fig. 7.5 / Sec. VII-C for each planner: ``(P,)``.

    Every criterion but SR is min-max normalized across the planners; TC, GC and TL score
    ``1 - normalized`` (less is better), MD scores ``normalized``, SR its fraction. The sum
    over ``criteria`` is the score. With Table 7.7's own numbers (TC in any one unit, GC /
    TL / MD means) this gives 3.081, 1.985, 2.801, 3.136, 4.292, 4.987 against the printed
    3.081, 1.986, 2.802, 3.136, 4.293, 4.987: the paper evidently normalized unrounded means.

    A criterion on which all planners tie scores 1 for everyone; a planner without
    successful trials (NaN TL / MD) scores 0 on those criteria and is left out of their
    min and max.
    """
    unknown = set(criteria) - set(ALL_CRITERIA)
    if unknown:
        raise ValueError(f"paper_score: unknown criteria {sorted(unknown)}")
    if not rows:
        return np.zeros(0)
    columns = {
        "tc": np.array([r.training_cost for r in rows], dtype=float),
        "gc": np.array([r.generation_cost for r in rows], dtype=float),
        "tl": np.array([r.trajectory_length for r in rows], dtype=float),
        "md": np.array([r.min_distance for r in rows], dtype=float),
    }
    total = np.zeros(len(rows))
    for name in criteria:
        if name == "sr":
            part = np.array([r.success_rate for r in rows], dtype=float)
        elif name == "md":
            part = _minmax(columns["md"], constant=1.0)
        else:
            part = 1.0 - _minmax(columns[name], constant=0.0)
        total += np.nan_to_num(part, nan=0.0)
    return total
