"""Sampling a joint trajectory in time, as a ``joint_trajectory_controller`` does.

:class:`TrajectoryFollower` is the fake arm's core: it holds the latest commanded trajectory
(which replaces the previous one, like the controller's topic interface), and answers the
joint state at any time: cubic Hermite between points when every point has velocities,
linear otherwise; before the first point it moves from the state it had when the command
came in, after the last point it holds the last point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sample_trajectory(
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray | None,
    t: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``q, q̇: (dof,)`` at time ``t`` of ``times (N,)``, ``positions (N, dof)``.

    Cubic Hermite on each interval when ``velocities (N, dof)`` is given, else linear;
    clamped to the first and last point (velocity 0 outside).
    """
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if t <= times[0]:
        return positions[0].copy(), np.zeros(positions.shape[1])
    if t >= times[-1]:
        return positions[-1].copy(), np.zeros(positions.shape[1])
    i = int(np.searchsorted(times, t, side="right")) - 1
    h = times[i + 1] - times[i]
    s = (t - times[i]) / h
    p0, p1 = positions[i], positions[i + 1]
    if velocities is None:
        return p0 + s * (p1 - p0), (p1 - p0) / h
    m0, m1 = h * velocities[i], h * velocities[i + 1]
    s2, s3 = s * s, s * s * s
    q = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (3 * s2 - 2 * s3) * p1
    q = q + (s3 - s2) * m1
    qd = (6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (6 * s - 6 * s2) * p1
    qd = (qd + (3 * s2 - 2 * s) * m1) / h
    return q, qd


@dataclass
class _Active:
    start: float
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None


class TrajectoryFollower:
    """The joint state of an ideal arm that executes the commanded trajectories.

    Args:
        joint_names: ``(dof,)`` the arm's joints (the order of every array here).
        initial: ``(dof,)`` joint positions before any command (rad).
    """

    def __init__(self, joint_names: tuple[str, ...], initial: np.ndarray) -> None:
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (len(joint_names),):
            raise ValueError(f"TrajectoryFollower: initial must be ({len(joint_names)},)")
        self.joint_names = tuple(joint_names)
        self._hold = initial.copy()
        self._active: _Active | None = None
        self._previous: _Active | None = None
        self.commands = 0

    def command(
        self,
        joint_names: list[str] | tuple[str, ...],
        times: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray | None,
        start: float,
        now: float,
    ) -> None:
        """Replace the current trajectory; ``start`` = time its ``times`` count from.

        Joints are matched by name (all the arm's joints must be present). A first point
        later than 0 is reached from the current state, as the controller does.
        """
        missing = [j for j in self.joint_names if j not in joint_names]
        if missing:
            raise ValueError(f"trajectory lacks joints {missing}")
        times = np.asarray(times, dtype=float)
        if times.ndim != 1 or len(times) == 0 or np.any(np.diff(times) <= 0) or times[0] < 0:
            raise ValueError("trajectory times must be >= 0 and strictly increasing")
        cols = [list(joint_names).index(j) for j in self.joint_names]
        pos = np.asarray(positions, dtype=float)[:, cols]
        vel = None if velocities is None else np.asarray(velocities, dtype=float)[:, cols]
        q_now, qd_now = self.state(now)
        if times[0] > 0:
            times = np.concatenate([[0.0], times])
            pos = np.vstack([q_now, pos])
            vel = None if vel is None else np.vstack([qd_now, vel])
        self._hold = q_now
        # A command that starts later (a future stamp) lets the current one run until then,
        # as the controller does; the hold is only for an arm that had no trajectory.
        self._previous = self._active if start > now else None
        self._active = _Active(start, times, pos, vel)
        self.commands += 1

    def state(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """``q, q̇: (dof,)`` at time ``now``."""
        active = self._active
        if active is not None and now < active.start and self._previous is not None:
            active = self._previous
        if active is None or now < active.start:
            return self._hold.copy(), np.zeros(len(self.joint_names))
        return sample_trajectory(
            active.times, active.positions, active.velocities, now - active.start
        )

    def done(self, now: float) -> bool:
        """True when no command is in progress at ``now``."""
        active = self._active
        return active is None or now - active.start >= active.times[-1]
