"""Time parameterization of joint paths with TOPP-RA (``toppra``), for the planner service.

The waypoints are densified (straight joint lines, at most ``densify_step`` rad per joint)
and joined by a cubic spline over the joint-space arc length, so the spline stays close to
the polyline the planner checked; TOPP-RA then finds the time-optimal speed along it under
``|q̇| ≤ v_max · s_v`` and ``|q̈| ≤ a_max · s_a``, at rest at both ends.

TOPP-RA enforces the limits at its grid points only; between them the spline's curvature
can exceed them by about a percent. The sampled trajectory is therefore checked on a grid
four times finer than the output, and TOPP-RA is re-run with limits tightened by the
observed ratio until it complies (no hand-written timing law, no silent fallback).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import toppra
from toppra import algorithm as toppra_algorithm
from toppra import constraint as toppra_constraint

from urplanner_core.env.space import densify
from urplanner_core.robot.model import RobotModel


class TimingError(ValueError):
    """TOPP-RA could not time the path within the limits (the message says why)."""


@dataclass(frozen=True)
class TimingConfig:
    """Settings of :func:`time_parameterize`.

    Attributes:
        sample_period: spacing of the returned points (s).
        max_points: cap on the returned points; a long, slow trajectory gets a coarser
            spacing instead of an oversized message.
        densify_step: largest joint step (rad) between the waypoints the spline passes
            through; smaller keeps the spline closer to the checked straight lines.
        max_tightenings: re-runs of TOPP-RA with tightened limits when the sampled
            trajectory exceeds them between grid points.
        acceleration_margin: fraction of the acceleration limit TOPP-RA gets first, so one
            run usually complies (its grid-point-only constraint overshoots in between).
        limit_tolerance: relative excess over a limit that still counts as within it.
    """

    sample_period: float = 0.02
    max_points: int = 2000
    densify_step: float = 0.05
    max_tightenings: int = 4
    acceleration_margin: float = 0.9
    limit_tolerance: float = 1e-9

    def __post_init__(self) -> None:
        if self.sample_period <= 0 or self.densify_step <= 0:
            raise ValueError("TimingConfig: sample_period and densify_step must be > 0")
        if not 0.0 < self.acceleration_margin <= 1.0:
            raise ValueError("TimingConfig: acceleration_margin must be in (0, 1]")
        if self.max_points < 2 or self.max_tightenings < 0 or self.limit_tolerance < 0:
            raise ValueError("TimingConfig: max_points >= 2, max_tightenings >= 0, tolerance >= 0")


@dataclass(frozen=True)
class TimedTrajectory:
    """A time-parameterized joint trajectory, in the robot's joint order.

    Attributes:
        joint_names: ``(dof,)`` joints, the columns of the arrays below.
        times: ``(N,)`` strictly increasing, from 0 (s).
        positions: ``(N, dof)`` (rad); the first row is the start configuration.
        velocities: ``(N, dof)`` (rad/s); zero in the first and last row.
        accelerations: ``(N, dof)`` (rad/s²).
    """

    joint_names: tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    def __post_init__(self) -> None:
        n, dof = len(self.times), len(self.joint_names)
        for arr in (self.positions, self.velocities, self.accelerations):
            if arr.shape != (n, dof):
                raise ValueError(f"TimedTrajectory: arrays must be ({n}, {dof})")
        if n == 0 or self.times[0] != 0.0 or np.any(np.diff(self.times) <= 0):
            raise ValueError("TimedTrajectory: times must start at 0 and strictly increase")
        for arr in (self.times, self.positions, self.velocities, self.accelerations):
            arr.setflags(write=False)

    @property
    def duration(self) -> float:
        """Time of the last point (s)."""
        return float(self.times[-1])

    def __len__(self) -> int:
        return len(self.times)


def _spline_path(q_path: np.ndarray, step: float) -> toppra.SplineInterpolator:
    """Cubic spline through the densified waypoints, parameterized by joint arc length."""
    dense, _ = densify(q_path, step)
    ds = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    keep = np.concatenate([[True], ds > 1e-12])
    dense = dense[keep]
    ss = np.concatenate([[0.0], np.cumsum(ds[ds > 1e-12])])
    return toppra.SplineInterpolator(ss, dense)


def _ratio(values: np.ndarray, limits: np.ndarray) -> float:
    return float(np.max(np.abs(values) / limits))


def time_parameterize(
    robot: RobotModel,
    q_path: np.ndarray,
    velocity_scaling: float,
    acceleration_scaling: float,
    config: TimingConfig | None = None,
) -> TimedTrajectory:
    """Time-optimal trajectory along ``q_path (T, dof)`` within the scaled joint limits.

    Args:
        robot: supplies ``velocity_limits`` (URDF) and ``acceleration_limits`` (spec).
        q_path: waypoints (rad), start first.
        velocity_scaling, acceleration_scaling: fractions of the limits, in (0, 1].
        config: sampling and spline settings.

    Raises:
        TimingError: TOPP-RA found no parameterization, the limits could not be met, or the
            spline leaves the joint position limits.
    """
    cfg = config or TimingConfig()
    q_path = np.asarray(q_path, dtype=float)
    if q_path.ndim != 2 or q_path.shape[1] != robot.dof or len(q_path) == 0:
        raise ValueError(f"q_path must be (T, {robot.dof}), got {q_path.shape}")
    if not np.all(np.isfinite(q_path)):
        raise ValueError("q_path must be finite")
    for label, value in (("velocity", velocity_scaling), ("acceleration", acceleration_scaling)):
        if not 0.0 < value <= 1.0:
            raise ValueError(f"{label} scaling must be in (0, 1], got {value}")
    names = tuple(robot.joint_names)
    steps = np.abs(np.diff(q_path, axis=0)).max(axis=1, initial=0.0)
    if not np.any(steps > 1e-12):
        zeros = np.zeros((1, robot.dof))
        return TimedTrajectory(names, np.zeros(1), q_path[:1].copy(), zeros, zeros.copy())

    v_max = robot.velocity_limits * velocity_scaling
    a_max = robot.acceleration_limits * acceleration_scaling
    path = _spline_path(q_path, cfg.densify_step)
    gridpoints = toppra.interpolator.propose_gridpoints(path, max_err_threshold=1e-3)
    # Velocity and acceleration limits are tightened separately: between grid points the
    # velocity exceeds its limit by well under 1 %, the acceleration by up to ~20 %.
    factor_v, factor_a = 1.0, cfg.acceleration_margin
    excess_v = excess_a = math.inf
    for _ in range(cfg.max_tightenings + 1):
        instance = toppra_algorithm.TOPPRA(
            [
                toppra_constraint.JointVelocityConstraint(v_max * factor_v),
                toppra_constraint.JointAccelerationConstraint(a_max * factor_a),
            ],
            path,
            gridpoints=gridpoints,
            parametrizer="ParametrizeConstAccel",
        )
        trajectory = instance.compute_trajectory(0.0, 0.0)
        if trajectory is None:
            raise TimingError(
                "TOPP-RA found no feasible time parameterization of the path "
                f"({len(q_path)} waypoints) within the scaled limits"
            )
        duration = float(trajectory.duration)
        if not (math.isfinite(duration) and duration > 0.0):
            raise TimingError(f"TOPP-RA returned an invalid duration {duration}")
        n = min(cfg.max_points, max(2, math.ceil(duration / cfg.sample_period) + 1))
        fine = np.linspace(0.0, duration, 4 * (n - 1) + 1)
        excess_v = _ratio(trajectory(fine, 1), v_max)
        excess_a = _ratio(trajectory(fine, 2), a_max)
        if max(excess_v, excess_a) <= 1.0 + cfg.limit_tolerance:
            break
        if excess_v > 1.0:
            factor_v *= 0.999 / excess_v
        if excess_a > 1.0:
            factor_a *= 0.99 / excess_a
    else:
        excess = max(excess_v, excess_a)
        raise TimingError(
            f"TOPP-RA's trajectory still exceeds the scaled limits by {100 * (excess - 1):.2f} % "
            f"after {cfg.max_tightenings} tightenings"
        )

    times = np.linspace(0.0, duration, n)
    positions = np.asarray(trajectory(times), dtype=float)
    velocities = np.asarray(trajectory(times, 1), dtype=float)
    accelerations = np.asarray(trajectory(times, 2), dtype=float)
    positions[0], positions[-1] = q_path[0], q_path[-1]
    velocities[0] = velocities[-1] = 0.0
    low = positions < robot.lower - cfg.limit_tolerance
    high = positions > robot.upper + cfg.limit_tolerance
    if np.any(low | high):
        j = int(np.flatnonzero(np.any(low | high, axis=0))[0])
        worst = max(
            float(np.max(robot.lower[j] - positions[:, j])),
            float(np.max(positions[:, j] - robot.upper[j])),
        )
        raise TimingError(
            f"the spline through the waypoints leaves the position limits of {names[j]} "
            f"by {worst:.2e} rad"
        )
    return TimedTrajectory(names, times, positions, velocities, accelerations)
