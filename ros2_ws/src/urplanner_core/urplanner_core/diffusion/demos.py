"""Demonstrations for ED2: k collision-free trajectories per sub-area of the target region.

Two sources: the classical expert (IK + OMPL RRTConnect in the parameterized space with
shortcutting: valid but non-optimal, like a human demonstration) or rollouts of a trained
policy (the paper's DC-RL condition). The target region is tiled into ``per_axis²``
sub-areas (25 as in Fig. 8.7); each demonstration aims at a uniform goal inside its
sub-area, is resampled to N_D waypoints and kept only if both the slab test and the exact
clearance check pass on the resampled path. The file format and its loader are
:mod:`urplanner_core.demonstrations`.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from urplanner_core.demonstrations import Demonstrations
from urplanner_core.env.space import path_is_free
from urplanner_core.scene.escape import planning_start
from urplanner_core.scene.scene import Scene, TargetRegion

if TYPE_CHECKING:
    from urplanner_core.planning.ompl_planner import OmplPlanner

#: How the classical expert picks a demonstration's goal configuration (``make_demonstrations``
#: ``consistent=True``); part of the expert cache's key, so caches of the former rule rebuild.
GOAL_RULE = "reference-posture-and-route"
#: IK runs per goal (fresh random seeds each) while no free solution lies within
#: :data:`NEAR_POSTURE` of the reference posture: the damped least squares from the
#: posture itself does not always converge, and the random seeds then land on any branch.
IK_TRIES = 4
#: Plans tried for the reference route, and the step (rad) its check densifies to.
ROUTE_TRIES = 3
ROUTE_CHECK_STEP = 0.002
#: Joint-space distance (rad, 2-norm) from the reference posture that ends the IK runs.
NEAR_POSTURE = 1.0
RRTCONNECT = "rrtconnect"


def sub_area_of(
    region: TargetRegion, positions: np.ndarray, per_axis: int = 5, margin: float = 0.0
) -> np.ndarray:
    """Sub-area index ``ix * per_axis + iy`` of world positions ``(n, 3)``; −1 outside.

    A position counts as inside when it lies in the region's box grown by ``margin`` (m)
    on every side; points in the margin belong to the nearest border cell.
    """
    rel = (np.asarray(positions, dtype=float) - region.center) / np.maximum(region.size, 1e-12)
    half = 0.5 + margin / np.maximum(region.size, 1e-12)
    flat = region.size <= 1e-12
    inside_xy = np.all(np.abs(rel[:, :2]) <= half[:2], axis=1)
    dz = np.abs(np.asarray(positions)[:, 2] - region.center[2])
    inside_z = np.where(flat[2], dz <= margin, np.abs(rel[:, 2]) <= half[2])
    cell = np.clip(np.floor((rel[:, :2] + 0.5) * per_axis).astype(int), 0, per_axis - 1)
    index = cell[:, 0] * per_axis + cell[:, 1]
    return np.where(inside_xy & inside_z, index, -1)


def resample(path: np.ndarray, n: int) -> np.ndarray:
    """A joint path ``(T, dof)`` as ``(n, dof)`` waypoints along the same polyline.

    With ``T ≤ n`` every original waypoint is kept and the ``n − 1`` intervals are shared
    out so that the largest per-joint step is as small as possible (no corner is cut, so
    the polyline and its collision status are unchanged). Longer paths are resampled
    uniformly by their max-joint arc length (corners may be cut: verify afterwards).
    """
    path = np.asarray(path, dtype=float)
    keep = np.concatenate([[True], np.any(np.abs(np.diff(path, axis=0)) > 1e-12, axis=1)])
    path = path[keep]
    if n < 2:
        raise ValueError("resample: n must be >= 2")
    if len(path) == 1:
        return np.repeat(path, n, axis=0)
    lengths = np.abs(np.diff(path, axis=0)).max(axis=1)
    if len(path) <= n:
        alloc = np.ones(len(lengths), dtype=int)
        for _ in range(n - 1 - len(lengths)):
            alloc[np.argmax(lengths / alloc)] += 1
        parts = [path[:1]]
        for i, m in enumerate(alloc):
            s = np.arange(1, m + 1)[:, None] / m
            parts.append(path[i] + s * (path[i + 1] - path[i]))
        return np.concatenate(parts)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.linspace(0.0, arc[-1], n)
    return np.stack([np.interp(s, arc, path[:, j]) for j in range(path.shape[1])], axis=1)


#: RRTConnect's search time per demonstration under a ``time_budget`` (s): the baseline's
#: 4 s missed half of the goals of a generated bins cell under a load of 3 on 2 cores,
#: where 15 s found every one in about 4 s.
BUDGETED_SEARCH_S = 10.0
#: Goals tried per demonstration under a ``time_budget`` before its sub-area is skipped.
BUDGETED_ATTEMPTS = 3


def _planner(scene: Scene, source: str, time_limit: float | None = None):
    if source == RRTCONNECT:
        from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner

        config = OmplConfig(algorithm="rrtconnect")
        if time_limit is not None:
            config = OmplConfig(algorithm="rrtconnect", time_limit=time_limit)
        return OmplPlanner(config)
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.planning.learned import resolve_policy_path
    from urplanner_core.planning.service_planner import ServicePlanner

    # As the planner service answers (fallback off): its rollouts with APE2 selection and
    # the pipeline's learned stages (terminal stage, proxy, ...), so a goal the rollout
    # alone reaches only to the policy's training orientation still gets its exact pose.
    return ServicePlanner(load_policy(resolve_policy_path(source), scene), timed=False)


def is_verified(scene: Scene, q_path: np.ndarray) -> bool:
    """Slab test on the expanded boxes and the exact clearance check on the real ones."""
    from urplanner_core.verify import check_path

    return path_is_free(scene, q_path) and check_path(scene, q_path).min_distance > 0.0


def nearest_free_ik(
    scene: Scene, base_T_goal: np.ndarray, reference: np.ndarray, rng: np.random.Generator
) -> np.ndarray | None:
    """The collision-free IK solution of ``base_T_goal`` closest to ``reference`` (and seeded
    from it) in one IK run, ``None`` without one."""
    from urplanner_core.env.space import in_collision
    from urplanner_core.planning.ik import IKConfig, solve_ik

    return solve_ik(
        scene.robot, base_T_goal, rng, reference, IKConfig(),
        in_collision=lambda q: in_collision(scene, q),
    ).best_free


def reference_posture(scene: Scene, rng: np.random.Generator) -> np.ndarray | None:
    """The posture the classical expert's demonstrations arrive in: the collision-free IK
    solution closest to the start configuration at the target region's centre (nominal
    orientation); ``None`` when IK finds none there."""
    region = scene.target_region
    base_T_goal = scene.goal_in_base(region.center, region.rotation)
    return nearest_free_ik(scene, base_T_goal, planning_start(scene), rng)


def goal_configuration(
    scene: Scene, base_T_goal: np.ndarray, posture: np.ndarray, rng: np.random.Generator
) -> np.ndarray | None:
    """The collision-free IK solution of ``base_T_goal`` closest to ``posture`` (seeded from
    it), ``None`` without one. Ranked by closeness to one posture, neighbouring goals get
    neighbouring configurations; ranked by closeness to each query's start, IK's random
    seeds flip wrist and elbow branches from goal to goal (on a cage cell, demonstrations to
    goals 3 cm apart ended a median 2.6 rad apart), and a policy cloned from them averages
    the branches."""
    best, gap = None, np.inf
    for _ in range(IK_TRIES):
        q = nearest_free_ik(scene, base_T_goal, posture, rng)
        if q is not None and np.linalg.norm(q - posture) < gap:
            best, gap = q, float(np.linalg.norm(q - posture))
        if gap <= NEAR_POSTURE:
            break
    return best


def reference_route(
    scene: Scene,
    planner: OmplPlanner,
    posture: np.ndarray,
    rng: np.random.Generator,
    timeout: float,
) -> np.ndarray | None:
    """An RRTConnect route from the start to ``posture`` that stays free however it is
    resampled: checked at :data:`ROUTE_CHECK_STEP` and verified at its vertices, so that
    the demonstrations that share it do not fail their own check where a grazing contact
    falls between one resampling's points; up to :data:`ROUTE_TRIES` plans, else ``None``."""
    for _ in range(ROUTE_TRIES):
        found = planner.plan_to_configuration(
            scene, posture, planning_start(scene), rng, timeout
        )
        if found.path is None:
            continue
        route = np.asarray(found.path.positions, dtype=float)
        if path_is_free(scene, route, ROUTE_CHECK_STEP) and is_verified(scene, route):
            return route
    return None


def _as_route(scene: Scene, path: np.ndarray) -> np.ndarray | None:
    """``path`` as the demonstrations' route where no :func:`reference_route` was found
    (RRTConnect misses most queries in the cell): the first verified demonstration's plan,
    if it passes the route's finer check."""
    return path if path_is_free(scene, path, ROUTE_CHECK_STEP) else None


def along_route(scene: Scene, route: np.ndarray, q_goal: np.ndarray) -> np.ndarray | None:
    """``route (T, dof)`` (a free path from the start) up to its first vertex from which the
    straight joint line to ``q_goal`` is free, then that line; ``None`` when no vertex has
    one. Demonstrations that share a route share their way through the cell, so that a
    policy cloned from them does not average RRTConnect's random detours."""
    for i in range(len(route)):
        leg = np.array([route[i], q_goal])
        if path_is_free(scene, leg):
            return np.vstack([route[: i + 1], q_goal[None]])
    return None


def make_demonstrations(
    scene: Scene,
    k: int,
    source: str = RRTCONNECT,
    seed: int = 0,
    n_d: int = 80,
    per_axis: int = 5,
    attempts: int = 20,
    timeout: float = 10.0,
    progress: bool = False,
    time_budget: float | None = None,
    consistent: bool = True,
) -> Demonstrations:
    """``k`` verified demonstrations per sub-area, ``(per_axis² · k, n_d, dof)`` in all.

    Args:
        scene: the workcell (demonstrations start at its start configuration).
        k: demonstrations per sub-area (the paper: 1, 5, 10, 20).
        source: ``"rrtconnect"`` or a policy (file or shipped name) answered by the service
            pipeline (fallback off: rollouts with APE2 selection and the learned stages).
        seed: seeds goals and planners.
        n_d: waypoints per demonstration (Table I: 80).
        per_axis: sub-areas per axis of the target region.
        attempts: goals tried per demonstration before giving up (``ValueError``).
        timeout: per-query planning timeout (s).
        time_budget: wall time (s) for all of them. With it, the sub-areas take turns
            (one demonstration each, then the next round), RRTConnect searches up to
            :data:`BUDGETED_SEARCH_S` per goal, a sub-area without a verified
            demonstration in :data:`BUDGETED_ATTEMPTS` (or ``attempts``, if fewer) goals is
            skipped instead of refused, and generation stops when the time is spent
            (``ValueError`` only when not one was found):
            on a cell where RRTConnect needs seconds per query and misses half of them,
            125 demonstrations took 14 minutes. ``None``: every one, sub-area by sub-area.
        consistent: (RRTConnect only) every demonstration ends in the goal configuration
            closest to one :func:`reference_posture` (:func:`goal_configuration`) and
            follows one :func:`reference_route` as far as it can (:func:`along_route`);
            RRTConnect plans to that configuration where the route gives no verified
            path. ``False``: each plans to the IK solution closest to the start on its own
            (the paper's demonstrations). The route counts against ``time_budget``.
    """
    from tqdm import tqdm

    if k < 1 or per_axis < 1:
        raise ValueError("make_demonstrations: k and per_axis must be >= 1")
    region = scene.target_region
    rng = np.random.default_rng(seed)
    if time_budget is None:
        planner = _planner(scene, source)
    else:
        planner = _planner(scene, source, BUDGETED_SEARCH_S)
        attempts = min(attempts, BUDGETED_ATTEMPTS)
        timeout = max(timeout, BUDGETED_SEARCH_S + 2.0)
    end = None if time_budget is None else time.perf_counter() + time_budget
    posture = route = None
    if consistent and source == RRTCONNECT:
        posture = reference_posture(scene, np.random.default_rng([seed, 3]))
        if posture is not None:
            route = reference_route(scene, planner, posture, np.random.default_rng([seed, 4]),
                                    timeout)
    centres = region.sub_area_centres(per_axis)
    cell = region.size / np.array([per_axis, per_axis, 1.0])
    trajs, goals, rots, areas = [], [], [], []
    bar = tqdm(total=len(centres) * k, desc=f"demos ({source})", disable=not progress)
    if time_budget is None:
        order = [a for a in range(len(centres)) for _ in range(k)]
    else:
        order = [a for _ in range(k) for a in range(len(centres))]
    for area in order:
        if end is not None and time.perf_counter() >= end:
            break
        found = None
        for _ in range(attempts):
            pos = centres[area] + (rng.random(3) - 0.5) * cell
            _, rot = region.sample(rng, 1)
            base_T_goal = scene.goal_in_base(pos, rot[0])
            left = timeout if end is None else min(timeout, end - time.perf_counter())
            if left <= 0:
                break
            start = planning_start(scene)
            if posture is None:
                result = planner.plan(scene, base_T_goal, start, rng, left)
            else:
                q_goal = goal_configuration(scene, base_T_goal, posture, rng)
                if q_goal is None:
                    continue
                path = None if route is None else along_route(scene, route, q_goal)
                if path is not None and is_verified(scene, resample(path, n_d)):
                    found = resample(path, n_d)
                    break
                result = planner.plan_to_configuration(scene, q_goal, start, rng, left)
            if result.path is None:
                continue
            traj = resample(result.path.positions, n_d)
            if is_verified(scene, traj):
                found = traj
                if posture is not None and route is None:
                    route = _as_route(scene, np.asarray(result.path.positions, dtype=float))
                break
        if found is None:
            if end is None:
                raise ValueError(
                    f"make_demonstrations: no verified demonstration for sub-area {area} in "
                    f"{attempts} attempts ({source})"
                )
            continue
        trajs.append(found)
        goals.append(pos)
        rots.append(rot[0])
        areas.append(area)
        bar.update(1)
    if not trajs:
        raise ValueError(
            f"make_demonstrations: no verified demonstration in {time_budget:g} s ({source})"
        )
    bar.close()
    return Demonstrations(
        trajectories=np.array(trajs),
        goals=np.array(goals),
        goal_rotations=np.array(rots),
        sub_area=np.array(areas, dtype=np.int64),
        source=source,
        k=k,
        per_axis=per_axis,
        seed=seed,
        scene_name=scene.name,
        scene_hash=scene.content_hash,
        joint_names=tuple(scene.robot.joint_names),
    )

