"""Time parameterization of joint paths with TOPP-RA (``toppra``), for the planner service.

The waypoints are densified (straight joint lines, at most ``densify_step`` rad per joint)
and joined by a cubic spline over the joint-space arc length, so the spline stays close to
the polyline the planner checked; TOPP-RA then finds the time-optimal speed along it under
``|q̇| ≤ v_max · s_v`` and ``|q̈| ≤ a_max · s_a``, at rest at both ends, on a grid of
``grid_per_knot`` points per spline segment.

A cubic spline through waypoints that run along a joint limit overshoots it (by ~1e-3 rad
between waypoints at the limit, which the policies' clipped joints produce). Where the
cubic spline leaves the position limits, the path is the shape-preserving piecewise cubic
Hermite interpolant (PCHIP) instead: on every segment it stays between its two waypoints,
so a path whose waypoints are within the limits stays within them, for every robot. PCHIP
is C¹ (the acceleration may jump at the waypoints, as with MoveIt's TOTG); the cubic spline
(C²) is kept wherever it fits.

TOPP-RA enforces the limits at its grid points only; between them the spline's curvature
can exceed them (the acceleration by up to ~20 %). The parameterization is therefore
evaluated on a grid four times finer than the output and, where it exceeds a limit, slowed
down by the uniform time scaling ``t → k·t`` with ``k = max(v_excess, √a_excess)``: the
path and the rest-to-rest ends stay the same, velocities scale by 1/k and accelerations by
1/k², so the result complies exactly (no hand-written timing law, no second solve).
TOPP-RA's own ``ParametrizeConstAccel`` law (constant path acceleration between grid
points) is evaluated from TOPP-RA's public output (the path velocity at each grid point),
rather than with its per-sample Python loop: the law, the spline and both its derivatives
in one compiled pass over scipy's piecewise-cubic coefficients (the same arithmetic). The
solve itself is TOPP-RA's, stage by stage through toppra's compiled seidel solver
(:func:`rest_to_rest_velocities`: the same path velocities, without its per-stage Python).
The cubic spline is scipy's not-a-knot ``CubicSpline`` (toppra's ``SplineInterpolator``),
its knot system solved by LAPACK directly and its values taken in the compiled pass
(:class:`CubicPath`; scipy's input checks cost ~5x the solve on a path's ~30 knots).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np
import toppra
from scipy.interpolate import PchipInterpolator
from scipy.linalg import lapack
from toppra import algorithm as toppra_algorithm
from toppra import constraint as toppra_constraint
from toppra.algorithm import ParameterizationReturnCode
from toppra.constants import SMALL as TOPPRA_SMALL
from toppra.constants import TINY as TOPPRA_TINY
from toppra.interpolator import AbstractGeometricPath

from urplanner_core.env.space import densify
from urplanner_core.robot.model import RobotModel


def _cache_solver_check() -> None:
    """Answer toppra's solver check from a cache: every ``TOPPRA`` instance asks importlib
    whether its optional QP solvers (qpOASES, cvxpy) are installed, a file-system search
    that costs about 0.3 ms of a ~4 ms solve here. What is installed does not change while
    a process runs (only the ``seidel`` solver is used here)."""
    check = toppra.solverwrapper.available_solvers
    if not hasattr(check, "cache_info"):
        toppra.solverwrapper.available_solvers = lru_cache(maxsize=2)(check)


_cache_solver_check()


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
        corner_span: ``None``: every straight segment is densified at ``densify_step``.
            A value (rad): only the first and last ``corner_span`` of each segment are,
            the middle of a long segment gets knots 4× farther apart. A cubic spline's
            bend at a corner dies out within a few knots, so the middle of a straight
            segment stays straight while TOPP-RA solves on fewer grid points (shortcut
            paths are a few long segments).
        grid_per_knot: TOPP-RA grid points per segment of the spline (between two densified
            waypoints); more gives a faster trajectory at a higher cost.
        acceleration_margin: fraction of the acceleration limit TOPP-RA gets, so that the
            overshoot between its grid points needs little time scaling.
        limit_tolerance: relative excess over a limit that still counts as within it.
    """

    sample_period: float = 0.02
    max_points: int = 2000
    densify_step: float = 0.05
    corner_span: float | None = None
    grid_per_knot: int = 4
    acceleration_margin: float = 0.9
    limit_tolerance: float = 1e-9

    def __post_init__(self) -> None:
        if self.sample_period <= 0 or self.densify_step <= 0:
            raise ValueError("TimingConfig: sample_period and densify_step must be > 0")
        if not 0.0 < self.acceleration_margin <= 1.0:
            raise ValueError("TimingConfig: acceleration_margin must be in (0, 1]")
        if self.corner_span is not None and self.corner_span <= 0:
            raise ValueError("TimingConfig: corner_span must be > 0 or None")
        if self.max_points < 2 or self.grid_per_knot < 1 or self.limit_tolerance < 0:
            raise ValueError("TimingConfig: max_points >= 2, grid_per_knot >= 1, tolerance >= 0")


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


class _WaypointPath(AbstractGeometricPath):
    """A TOPP-RA path through waypoints ``_q (T, dof)`` at path parameters ``ss_waypoints
    (T,)``: what toppra reads of it besides the values (:class:`PchipPath`,
    :class:`CubicPath`)."""

    ss_waypoints: np.ndarray
    _q: np.ndarray

    @property
    def dof(self) -> int:
        """Number of joints."""
        return self._q.shape[1]

    @property
    def path_interval(self) -> np.ndarray:
        """``(2,)`` first and last path parameter."""
        return np.array([self.ss_waypoints[0], self.ss_waypoints[-1]])

    @property
    def duration(self) -> float:
        """Length of the path parameter interval."""
        return float(self.ss_waypoints[-1] - self.ss_waypoints[0])

    @property
    def waypoints(self) -> tuple[np.ndarray, np.ndarray]:
        """The path parameters and configurations it interpolates."""
        return self.ss_waypoints, self._q


class PchipPath(_WaypointPath):
    """Shape-preserving cubic Hermite path (scipy's PCHIP) for TOPP-RA.

    On each segment every joint moves monotonically between its two waypoints, so the path
    never leaves the box the waypoints span: no overshoot of a joint limit.

    Args:
        ss_waypoints: ``(T,)`` strictly increasing path parameters.
        waypoints: ``(T, dof)`` configurations.
    """

    def __init__(self, ss_waypoints: np.ndarray, waypoints: np.ndarray) -> None:
        self.ss_waypoints = np.asarray(ss_waypoints, dtype=float)
        self._q = np.asarray(waypoints, dtype=float)
        self._pchip = PchipInterpolator(self.ss_waypoints, self._q, axis=0)
        self._d1 = self._pchip.derivative(1)
        self._d2 = self._pchip.derivative(2)

    def __call__(self, path_positions: float | np.ndarray, order: int = 0) -> np.ndarray:
        """Positions (``order`` 0) or their first/second derivatives along the path."""
        fn = (self._pchip, self._d1, self._d2)[order]
        return fn(path_positions)


def _not_a_knot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The coefficients ``(4, m, dof)`` of scipy's ``CubicSpline(x, y)`` (not-a-knot ends)
    through ``m + 1 >= 4`` knots: the same tridiagonal system of the knots' slopes, solved
    by LAPACK's ``dgtsv`` (scipy's ``solve_banded`` calls its banded sibling), and the same
    Hermite coefficients, without scipy's input checks, which cost ~5x the solve here.
    Tested equal to scipy's."""
    dx = np.diff(x)
    slope = np.diff(y, axis=0) / dx[:, None]
    n = len(x)
    diag, lower, upper = np.empty(n), np.empty(n - 1), np.empty(n - 1)
    rhs = np.empty((n, y.shape[1]))
    diag[1:-1] = 2.0 * (dx[:-1] + dx[1:])
    upper[1:] = dx[:-1]
    lower[:-1] = dx[1:]
    rhs[1:-1] = 3.0 * (dx[1:, None] * slope[:-1] + dx[:-1, None] * slope[1:])
    # Not-a-knot: the third derivative is continuous at the second and the last-but-one knot.
    span = x[2] - x[0]
    diag[0], upper[0] = dx[1], span
    rhs[0] = ((dx[0] + 2.0 * span) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / span
    span = x[-1] - x[-3]
    diag[-1], lower[-1] = dx[-2], span
    rhs[-1] = (dx[-1] ** 2 * slope[-2] + (2.0 * span + dx[-1]) * dx[-2] * slope[-1]) / span
    *_, slopes, info = lapack.dgtsv(lower, diag, upper, rhs)
    if info != 0:
        raise TimingError(f"the spline's knot system is singular (LAPACK dgtsv info {info})")
    t = (slopes[:-1] + slopes[1:] - 2.0 * slope) / dx[:, None]
    c = np.empty((4, n - 1, y.shape[1]))
    c[0] = t / dx[:, None]
    c[1] = (slope - slopes[:-1]) / dx[:, None] - t
    c[2] = slopes[:-1]
    c[3] = y[:-1]
    return c


class CubicPath(_WaypointPath):
    """The not-a-knot cubic spline through the waypoints for TOPP-RA: toppra's
    ``SplineInterpolator`` path (scipy's ``CubicSpline``), its coefficients from
    :func:`_not_a_knot` and its positions and derivatives evaluated in one compiled pass
    (:func:`_eval_cubic`, scipy's ``PPoly`` rule, extrapolating at the ends).

    Args:
        ss_waypoints: ``(T,)`` strictly increasing path parameters, ``T >= 4``.
        waypoints: ``(T, dof)`` configurations.
    """

    def __init__(self, ss_waypoints: np.ndarray, waypoints: np.ndarray) -> None:
        self.ss_waypoints = np.ascontiguousarray(ss_waypoints, dtype=float)
        self._q = np.asarray(waypoints, dtype=float)
        if len(self.ss_waypoints) < 4 or self._q.shape[0] != len(self.ss_waypoints):
            raise ValueError("CubicPath: at least 4 knots, one configuration per knot")
        self.breakpoints = self.ss_waypoints
        self.coefficients = _not_a_knot(self.ss_waypoints, self._q)

    def __call__(self, path_positions: float | np.ndarray, order: int = 0) -> np.ndarray:
        """Positions (``order`` 0) or their first/second derivatives along the path."""
        if order not in (0, 1, 2):
            raise ValueError(f"Invalid order {order}")
        s = np.asarray(path_positions, dtype=float)
        values = _eval_cubic(self.breakpoints, self.coefficients, np.ascontiguousarray(
            s.reshape(-1)))[order]
        return values.reshape(*s.shape, self.dof)


def _corner_densify(q_path: np.ndarray, step: float, span: float) -> np.ndarray:
    """``q_path (T, dof)`` with knots every ``step`` rad within ``span`` of each waypoint
    and every ``4 step`` in between (the largest joint change measures distance); one
    compiled pass (:func:`_corner_knots`)."""
    q_path = np.require(q_path, np.float64, ("C", "W"))  # one compiled specialization
    return _corner_knots(q_path, float(step), float(span))


@numba.njit(cache=True, nogil=True)
def _corner_knots(
    q_path: np.ndarray, step: float, span: float
) -> np.ndarray:  # pragma: no cover - compiled; tested
    """:func:`_corner_densify`: per segment of ``q_path``, the path fractions ``t / length``
    of the sorted distinct knot distances ``t`` (rounded to 1e-12 rad): every ``step`` from
    each end up to ``min(span, length / 2)``, and ``n`` equal pieces of the middle."""
    dof = q_path.shape[1]
    out = [q_path[0].copy()]
    for k in range(q_path.shape[0] - 1):
        a, b = q_path[k], q_path[k + 1]
        length = np.abs(b - a).max()
        if length <= 1e-12:
            continue
        near = min(span, 0.5 * length)
        fine = np.arange(step, near + 1e-12, step)  # from each end, every step
        middle = length - 2 * near
        n = max(1, math.ceil(middle / (4 * step) - 1e-12))
        coarse = near + middle * np.arange(n + 1) / n  # near ... length - near
        t = np.concatenate((fine, coarse, length - fine, np.array([length])))
        t = np.sort(np.round(t, 12))
        last = 0.0
        for x in t:
            if x > 1e-12 and x != last:
                out.append(a + (x / length) * (b - a))
                last = x
    dense = np.empty((len(out), dof))
    for i in range(len(out)):
        dense[i] = out[i]
    return dense


def _spline_paths(
    q_path: np.ndarray,
    step: float,
    lower: np.ndarray,
    upper: np.ndarray,
    tol: float,
    corner_span: float | None = None,
) -> list[Callable[[], AbstractGeometricPath]]:
    """Paths through the densified waypoints, parameterized by joint arc length, in the
    order to try: the cubic spline (unless it visibly leaves ``[lower, upper]`` at eight
    points per segment), then the PCHIP path, which cannot leave them. Each is built when
    called (PCHIP is rarely needed)."""
    if corner_span is None:
        dense, _ = densify(q_path, step)
    else:
        dense = _corner_densify(q_path, step, corner_span)
    ds = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    keep = np.concatenate([[True], ds > 1e-12])
    dense = dense[keep]
    ss = np.concatenate([[0.0], np.cumsum(ds[ds > 1e-12])])
    def pchip() -> AbstractGeometricPath:
        return PchipPath(ss, dense)

    # scipy takes 2 and 3 knots as a line and a parabola: toppra's own spline there.
    spline = CubicPath(ss, dense) if len(ss) >= 4 else toppra.SplineInterpolator(ss, dense)
    near = (dense.min(axis=0) - lower < 0.01) | (upper - dense.max(axis=0) < 0.01)
    if near.any():
        # Only joints that come near a limit can overshoot it.
        probe = spline(np.linspace(0.0, ss[-1], 8 * (len(ss) - 1) + 1))[:, near]
        if np.any(probe < lower[near] - tol) or np.any(probe > upper[near] + tol):
            return [pchip]
    return [lambda: spline, pchip]


@lru_cache(maxsize=64)
def _constraints(v_max: tuple[float, ...], a_max: tuple[float, ...]) -> tuple[object, object]:
    """TOPP-RA's joint velocity and acceleration constraints, built once per limit set.

    They hold only the limits (read, never written, by a solve), and building one formats
    its arrays into messages, which costs more than the rest of a short solve.
    """
    return (
        toppra_constraint.JointVelocityConstraint(np.array(v_max)),
        toppra_constraint.JointAccelerationConstraint(np.array(a_max)),
    )


def _gridpoints(
    path: AbstractGeometricPath, per_knot: int, coarse_step: float | None = None
) -> np.ndarray:
    """``per_knot`` evenly spaced grid points per spline segment, both ends included.

    With ``coarse_step``, segments whose largest joint change exceeds it (the middle of a
    long straight segment, see ``TimingConfig.corner_span``) get one: along a straight
    line the path's second derivative vanishes, so the constraints are linear in (ṡ², s̈)
    with constant coefficients and TOPP-RA's constant-acceleration law between grid points
    is exact there; the extra points are needed only where the path bends.
    """
    knots, q = path.waypoints
    knots = np.asarray(knots, dtype=float)
    counts = np.full(len(knots) - 1, per_knot)
    if coarse_step is not None:
        counts[np.abs(np.diff(np.asarray(q), axis=0)).max(axis=1) > coarse_step] = 1
    seg = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    frac = (np.arange(seg.size) - np.repeat(first, counts)) / np.repeat(counts, counts)
    inner = knots[seg] + np.diff(knots)[seg] * frac
    return np.concatenate([inner, knots[-1:]])


class _Parameterization:
    """TOPP-RA's solution on its grid, under ``ParametrizeConstAccel``'s law, vectorized and
    time-scaled by k.

    TOPP-RA's public output is the path velocity ``ṡ_i`` at each grid point ``s_i``
    (``problem_data.sd_vec`` on ``problem_data.gridpoints``). Between grid points the path
    parameter moves with constant acceleration ``u_i = (ṡ_{i+1}² − ṡ_i²) / (2 (s_{i+1} −
    s_i))``, reached at ``t_{i+1} = t_i + 2 (s_{i+1} − s_i) / (ṡ_i + ṡ_{i+1})``, so
    ``s(t) = s_i + ṡ_i (t − t_i) + u_i (t − t_i)² / 2``: toppra's own
    ``ParametrizeConstAccel``, with the same arithmetic, evaluated for all samples at once
    rather than in its per-sample Python loop. The time scaling ``t → k·t`` evaluates that
    at ``t / k`` with ``ṡ / k`` and ``s̈ / k²``.
    """

    def __init__(
        self, gridpoints: np.ndarray, sd: np.ndarray, path: AbstractGeometricPath
    ) -> None:
        self.path = path
        self.s = np.asarray(gridpoints, dtype=float)
        self.sd = np.asarray(sd, dtype=float)
        ds = np.diff(self.s)
        self.u = 0.5 * np.diff(self.sd**2) / ds
        # cumsum adds in order, as toppra's loop does: the same times to the last bit.
        self.t = np.concatenate([[0.0], np.cumsum(2 * ds / (self.sd[:-1] + self.sd[1:]))])
        self.duration = float(self.t[-1] - self.t[0])
        self.scale = 1.0
        self._pieces = _cubic_pieces(path)

    def __call__(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations ``(N, dof)`` at ``times`` (scaled)."""
        k = self.scale
        tau = np.asarray(times, dtype=float) / k + self.t[0]
        i = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.u) - 1)
        dt = tau - self.t[i]
        s = np.clip(self.s[i] + dt * self.sd[i] + 0.5 * dt**2 * self.u[i], 0.0, self.s[-1])
        sd = (self.sd[i] + dt * self.u[i]) / k
        sdd = self.u[i] / k**2
        if self._pieces is None:
            q, dq, ddq = self.path(s), self.path(s, 1), self.path(s, 2)
        else:  # the same piecewise cubic, its three evaluations in one compiled pass
            q, dq, ddq = _eval_cubic(*self._pieces, np.ascontiguousarray(s))
        return q, dq * sd[:, None], ddq * (sd**2)[:, None] + dq * sdd[:, None]

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`__call__`, for a piecewise cubic path in one compiled pass (the law, the
        spline and the chain rule: :func:`_sample_cubic`, the same arithmetic)."""
        if self._pieces is None:
            return self(times)
        times = np.ascontiguousarray(times, dtype=float)
        return _sample_cubic(self.t, self.s, self.sd, self.u, self.scale, times, *self._pieces)


def rest_to_rest_velocities(instance: toppra_algorithm.TOPPRA) -> np.ndarray | None:
    """TOPP-RA's rest-to-rest path velocities ``ṡ_i (N+1,)`` on ``instance``'s grid, or
    ``None`` where its solve needs its own numerical-recovery path.

    This is ``instance.compute_parameterization(0, 0)`` step for step: the backward pass of
    controllable sets and the greedy forward pass, each stage an LP solved by toppra's
    compiled seidel solver wrapper with the same objective vectors, bounds and clamps
    (``TINY``, the 0.9999 shrink), so the result is the same to the last bit (tested).
    toppra wraps every solver call in per-stage Python (new arrays, NaN and logging checks)
    that costs ~10x the compiled solve; this loop calls the solver directly. Where toppra
    would take a recovery branch (a NaN controllable set, an uncontrollable start, a forward
    step that needs its retries), this returns ``None`` and the caller runs toppra's own
    ``compute_parameterization``.
    """
    solver = instance.solver_wrapper
    n = solver.get_no_stages()
    deltas = solver.get_deltas()
    n_vars = solver.get_no_vars()
    upper = np.zeros(n_vars)
    upper[0], upper[1] = 1e-9, -1.0
    lower = -upper
    k_lo = np.zeros(n + 1)
    k_hi = np.zeros(n + 1)  # K[N] = [0, 0]: at rest at the end
    solve = solver.solve_stagewise_optim
    nan = math.nan
    solver.setup_solver()
    try:
        for i in range(n - 1, -1, -1):
            hi = solve(i, None, upper, nan, nan, k_lo[i + 1], k_hi[i + 1])[1]
            lo = solve(i, None, lower, nan, nan, k_lo[i + 1], k_hi[i + 1])[1]
            if math.isnan(lo) or math.isnan(hi):
                return None
            k_lo[i], k_hi[i] = max(lo, 0.0), hi
    finally:
        solver.close_solver()
    if TOPPRA_SMALL < k_lo[0] or k_hi[0] + TOPPRA_SMALL < 0.0:
        return None  # the start at rest is not controllable
    xs = np.zeros(n + 1)
    step = np.zeros(n_vars)
    step[1] = -1.0
    solver.setup_solver()
    try:
        for i in range(n):
            step[0] = -2.0 * deltas[i]
            u = solve(i, None, step, xs[i], xs[i], k_lo[i + 1], k_hi[i + 1])[0]
            if math.isnan(u):
                return None
            x_next = xs[i] + 2 * deltas[i] * u
            x_next = max(x_next - TOPPRA_TINY, 0.9999 * x_next)
            xs[i + 1] = min(k_hi[i + 1], max(k_lo[i + 1], x_next))
    finally:
        solver.close_solver()
    return np.sqrt(xs)


def _cubic_pieces(path: AbstractGeometricPath) -> tuple[np.ndarray, np.ndarray] | None:
    """The breakpoints ``(m + 1,)`` and coefficients ``(4, m, dof)`` of ``path``'s scipy
    piecewise cubic (toppra's ``SplineInterpolator``, :class:`PchipPath`,
    :class:`CubicPath`), else ``None``."""
    if getattr(path, "coefficients", None) is not None:  # a CubicPath
        return path.breakpoints, path.coefficients
    poly = getattr(path, "cspl", None)
    if poly is None:
        poly = getattr(path, "_pchip", None)
    c = getattr(poly, "c", None)
    if c is None or c.ndim != 3 or c.shape[0] != 4:
        return None
    return np.ascontiguousarray(poly.x, dtype=float), np.ascontiguousarray(c, dtype=float)


@numba.njit(cache=True, nogil=True)
def _eval_cubic(
    x: np.ndarray, c: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tested
    """scipy's ``PPoly`` evaluation of a piecewise cubic and its first two derivatives at
    ``s (n,)``: the piece of ``s`` by ``searchsorted(x, s, 'right') - 1`` clipped to the
    pieces (scipy's interval rule, extrapolating at the ends), Horner in ``t = s - x_i``."""
    m, dof = c.shape[1], c.shape[2]
    n = s.shape[0]
    q = np.empty((n, dof))
    dq = np.empty((n, dof))
    ddq = np.empty((n, dof))
    idx = np.searchsorted(x, s, side="right") - 1
    for k in range(n):
        i = min(max(idx[k], 0), m - 1)
        t = s[k] - x[i]
        for j in range(dof):
            c0, c1, c2, c3 = c[0, i, j], c[1, i, j], c[2, i, j], c[3, i, j]
            q[k, j] = ((c0 * t + c1) * t + c2) * t + c3
            dq[k, j] = (3.0 * c0 * t + 2.0 * c1) * t + c2
            ddq[k, j] = 6.0 * c0 * t + 2.0 * c1
    return q, dq, ddq


@numba.njit(cache=True, nogil=True)
def _sample_cubic(
    t: np.ndarray,
    s_grid: np.ndarray,
    sd_grid: np.ndarray,
    u: np.ndarray,
    k: float,
    times: np.ndarray,
    x: np.ndarray,
    c: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tested
    """:meth:`_Parameterization.__call__` along a piecewise cubic (breakpoints ``x``,
    coefficients ``c``): TOPP-RA's constant-acceleration law on its grid ``(t, s_grid,
    sd_grid, u)`` at ``times / k``, then :func:`_eval_cubic`'s rule and the chain rule."""
    n, m, dof = times.shape[0], c.shape[1], c.shape[2]
    last = u.shape[0] - 1
    q = np.empty((n, dof))
    dq = np.empty((n, dof))
    ddq = np.empty((n, dof))
    tau = times / k + t[0]
    idx = np.searchsorted(t, tau, side="right") - 1
    piece = np.empty(n, dtype=np.int64)
    s = np.empty(n)
    for r in range(n):
        i = min(max(idx[r], 0), last)
        dt = tau[r] - t[i]
        s[r] = min(max(s_grid[i] + dt * sd_grid[i] + 0.5 * dt**2 * u[i], 0.0), s_grid[-1])
    piece[:] = np.searchsorted(x, s, side="right") - 1
    for r in range(n):
        i = min(max(idx[r], 0), last)
        dt = tau[r] - t[i]
        sd = (sd_grid[i] + dt * u[i]) / k
        sdd = u[i] / k**2
        p = min(max(piece[r], 0), m - 1)
        h = s[r] - x[p]
        for j in range(dof):
            c0, c1, c2, c3 = c[0, p, j], c[1, p, j], c[2, p, j], c[3, p, j]
            d1 = (3.0 * c0 * h + 2.0 * c1) * h + c2
            q[r, j] = ((c0 * h + c1) * h + c2) * h + c3
            dq[r, j] = d1 * sd
            ddq[r, j] = (6.0 * c0 * h + 2.0 * c1) * (sd * sd) + d1 * sdd
    return q, dq, ddq


def warm_up(dof: int) -> None:
    """Load the compiled spline evaluation that :func:`time_parameterize` reaches only for
    some paths (the joint-limit probe of a path near a limit), so that no request compiles
    it; :func:`time_parameterize` of any path loads the others."""
    CubicPath(np.arange(4.0), np.zeros((4, dof)))(np.zeros(1))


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
        TimingError: TOPP-RA found no parameterization or the spline leaves the joint
            position limits.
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
    paths = _spline_paths(
        q_path, cfg.densify_step, robot.lower, robot.upper, cfg.limit_tolerance, cfg.corner_span
    )
    for k, make_path in enumerate(paths):
        times, fine = _time_along(make_path(), v_max, a_max, cfg, len(q_path))
        low = fine[0] < robot.lower - cfg.limit_tolerance
        high = fine[0] > robot.upper + cfg.limit_tolerance
        if not np.any(low | high):
            break
        if k + 1 < len(paths):
            continue
        j = int(np.flatnonzero(np.any(low | high, axis=0))[0])
        worst = max(
            float(np.max(robot.lower[j] - fine[0][:, j])),
            float(np.max(fine[0][:, j] - robot.upper[j])),
        )
        raise TimingError(
            f"the path through the waypoints leaves the position limits of {names[j]} "
            f"by {worst:.2e} rad (are the waypoints within the limits?)"
        )
    times = times[::4]
    positions, velocities, accelerations = (a[::4].copy() for a in fine)
    positions[0], positions[-1] = q_path[0], q_path[-1]
    velocities[0] = velocities[-1] = 0.0
    return TimedTrajectory(names, times, positions, velocities, accelerations)


def _time_along(
    path: AbstractGeometricPath,
    v_max: np.ndarray,
    a_max: np.ndarray,
    cfg: TimingConfig,
    n_waypoints: int,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """TOPP-RA along ``path``, time-scaled into the limits: the fine grid's times ``(4N-3,)``
    and positions, velocities, accelerations on it (the output is every 4th point)."""
    constraints = _constraints(
        tuple(v_max.tolist()), tuple((a_max * cfg.acceleration_margin).tolist())
    )
    instance = toppra_algorithm.TOPPRA(
        list(constraints),
        path,
        gridpoints=_gridpoints(
            path,
            cfg.grid_per_knot,
            None if cfg.corner_span is None else 1.5 * cfg.densify_step,
        ),
        solver_wrapper="seidel",
    )
    sd = rest_to_rest_velocities(instance)
    if sd is None:
        instance.compute_parameterization(0.0, 0.0)
        data = instance.problem_data
        if data.return_code != ParameterizationReturnCode.Ok:
            raise TimingError(
                "TOPP-RA found no feasible time parameterization of the path "
                f"({n_waypoints} waypoints) within the scaled limits"
            )
        sd = data.sd_vec
    param = _Parameterization(instance.problem_data.gridpoints, sd, path)
    if not (math.isfinite(param.duration) and param.duration > 0.0):
        raise TimingError(f"TOPP-RA returned an invalid duration {param.duration}")
    # Check on a grid 4x finer than the output (which is every 4th point of it); uniform
    # time scaling removes the overshoot between TOPP-RA's grid points exactly, and the
    # next pass confirms it on the grid of the scaled duration.
    for _ in range(8):
        duration = param.duration * param.scale
        n = min(cfg.max_points, max(2, math.ceil(duration / cfg.sample_period) + 1))
        times = np.linspace(0.0, duration, 4 * (n - 1) + 1)
        fine = param.sample(times)
        excess = max(_ratio(fine[1], v_max), math.sqrt(_ratio(fine[2], a_max)))
        if excess <= 1.0 + cfg.limit_tolerance:
            return times, fine
        param.scale *= excess * 1.001
    raise TimingError(
        f"the timed trajectory still exceeds the scaled limits by {100 * (excess - 1):.2f} %"
    )
