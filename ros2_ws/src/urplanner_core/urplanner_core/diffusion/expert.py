"""Expert memory (EM) from joint trajectories: verify, convert to (s, a, r, s′), store.

Each trajectory must pass the slab test on the expanded boxes
(:func:`urplanner_core.env.space.path_is_free`) and then the exact clearance check on the
real boxes (:func:`urplanner_core.verify.check_path`); any other is dropped. A kept one is
replayed in the parameterized space with its own final TCP pose as the goal (hindsight:
every collision-free trajectory demonstrates reaching where it ends): consecutive
waypoints give the action ``a_t = (q_{t+1} − q_t) / max_joint_step``; a step larger than
``max_joint_step`` on some joint is first split into equal sub-steps, so every action lies
in [−1, 1] and the environment maps ``s_t, a_t`` to exactly ``s_{t+1}``. Observations and
rewards come from :meth:`ReachEnv.evaluate`, as in training.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.diffusion.demos import sub_area_of
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.env.space import densify, path_is_free
from urplanner_core.safe_io import ARRAY_LIMIT, open_bounded
from urplanner_core.scene.scene import Scene

EXPERT_FORMAT = "urplanner-expert"


class Transitions(NamedTuple):
    """Transitions of one or more trajectories, as arrays.

    obs, next_obs: ``(N, obs_dim)``; actions: ``(N, dof)`` in [−1, 1]; rewards, dones:
    ``(N,)``; goals: ``(n, 4, 4)`` ``base_T_goal`` of each trajectory (its final TCP pose);
    lengths: ``(n,)`` transitions per trajectory.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    dones: np.ndarray
    goals: np.ndarray
    lengths: np.ndarray


def trajectory_transitions(env: ReachEnv, q_path: np.ndarray) -> Transitions:
    """(s, a, r, s′) of one joint path ``(T, dof)`` with goal = its final TCP pose."""
    q_path = np.asarray(q_path, dtype=float)
    step = env.max_joint_step
    # densify leaves steps within max_joint_step as they are and splits the others evenly.
    dense, _ = densify(q_path, step)
    base_T_goal = env.robot.tcp_pose(dense[-1:])[0]
    collided = env.evaluate(dense, base_T_goal).collided
    before = np.concatenate([[False], np.logical_or.accumulate(collided)[:-1]])
    ev = env.evaluate(dense, base_T_goal, collided_before=before)
    actions = np.clip(np.diff(dense, axis=0) / step, -1.0, 1.0)
    dirty = np.logical_or.accumulate(collided)[1:]
    dones = dirty if env.config.terminate_on_collision else np.zeros(len(actions), bool)
    return Transitions(
        ev.obs[:-1],
        actions,
        ev.reward[1:],
        ev.obs[1:],
        dones.astype(float),
        base_T_goal[None],
        np.array([len(actions)]),
    )


def trajectories_to_transitions(
    scene: Scene, trajectories: np.ndarray, env_config: EnvConfig | None = None
) -> Transitions:
    """:func:`trajectory_transitions` of every trajectory ``(n, T, dof)``, concatenated."""
    env = ReachEnv(scene, env_config)
    parts = [trajectory_transitions(env, traj) for traj in trajectories]
    if not parts:
        obs_dim, dof = env.obs_dim, env.action_dim
        return Transitions(
            np.zeros((0, obs_dim)),
            np.zeros((0, dof)),
            np.zeros(0),
            np.zeros((0, obs_dim)),
            np.zeros(0),
            np.zeros((0, 4, 4)),
            np.zeros(0, dtype=int),
        )
    return Transitions(*(np.concatenate(cols) for cols in zip(*parts, strict=True)))


@dataclass
class ExpertStats:
    """What :func:`fill_expert_memory` kept.

    generated: trajectories offered; kept: passed both checks; rejected_slab / rejected_exact:
    dropped by the slab test / by the exact check (after passing the slab test);
    transitions: rows stored in EM; yield_: kept / generated; inside: kept trajectories whose
    final TCP lies in the target region (grown by the position tolerance); coverage:
    fraction of the sub-areas reached by a kept trajectory's final TCP; per_area: kept
    trajectories ending in each sub-area.
    """

    generated: int = 0
    kept: int = 0
    rejected_slab: int = 0
    rejected_exact: int = 0
    transitions: int = 0
    yield_: float = 0.0
    inside: int = 0
    coverage: float = 0.0
    per_area: list[int] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready values."""
        out = asdict(self)
        out["yield"] = out.pop("yield_")
        return out


def verify_trajectories(scene: Scene, trajectories: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` passed the slab test, ``(n,)`` passed both (the exact check runs only then)."""
    from urplanner_core.verify import check_path

    slab = np.array([path_is_free(scene, t) for t in trajectories], dtype=bool)
    both = slab.copy()
    for i in np.flatnonzero(slab):
        both[i] = check_path(scene, trajectories[i]).min_distance > 0.0
    return slab, both


def coverage(
    scene: Scene, trajectories: np.ndarray, per_axis: int = 5
) -> tuple[int, float, list[int]]:
    """Final TCPs of ``(n, T, dof)``: how many end in the region, sub-area coverage, counts."""
    if len(trajectories) == 0:
        return 0, 0.0, [0] * per_axis**2
    base_T_tcp = scene.robot.tcp_pose(np.asarray(trajectories)[:, -1])
    world = base_T_tcp[:, :3, 3] @ scene.world_T_base[:3, :3].T + scene.world_T_base[:3, 3]
    area = sub_area_of(scene.target_region, world, per_axis, scene.position_tolerance)
    counts = np.bincount(area[area >= 0], minlength=per_axis**2)
    return int((area >= 0).sum()), float((counts > 0).mean()), counts.tolist()


def fill_expert_memory(
    scene: Scene,
    trajectories: np.ndarray,
    env_config: EnvConfig | None = None,
    capacity: int | None = None,
    per_axis: int = 5,
) -> tuple[ReplayBuffer, ExpertStats, np.ndarray]:
    """Verify ``trajectories (n, T, dof)`` and store the kept ones' transitions in an EM.

    Returns the EM (capacity: ``capacity`` or exactly the kept transitions), the stats and
    the ``(n,)`` mask of kept trajectories.
    """
    trajectories = np.asarray(trajectories, dtype=float)
    slab, kept = verify_trajectories(scene, trajectories)
    data = trajectories_to_transitions(scene, trajectories[kept], env_config)
    env = ReachEnv(scene, env_config)
    memory = ReplayBuffer(capacity or max(1, len(data.rewards)), env.obs_dim, env.action_dim)
    memory.add_many(data.obs, data.actions, data.rewards, data.next_obs, data.dones)
    inside, cov, counts = coverage(scene, trajectories[kept], per_axis)
    n = len(trajectories)
    stats = ExpertStats(
        generated=n,
        kept=int(kept.sum()),
        rejected_slab=int((~slab).sum()),
        rejected_exact=int((slab & ~kept).sum()),
        transitions=memory.size(),
        yield_=float(kept.mean()) if n else 0.0,
        inside=inside,
        coverage=cov,
        per_area=counts,
    )
    return memory, stats, kept


def save_expert_memory(path: str | os.PathLike[str], memory: ReplayBuffer) -> Path:
    """Write EM as ``.npz`` (keys ``obs``, ``actions``, ``rewards``, ``next_obs``, ``dones``)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    state = memory.state_dict()
    tmp = target.with_name(target.name + ".tmp.npz")
    np.savez(tmp, format=np.array(EXPERT_FORMAT), **{k: state[k] for k in _KEYS})
    os.replace(tmp, target)
    return target


_KEYS = ("obs", "actions", "rewards", "next_obs", "dones")


def load_expert_memory(path: str | os.PathLike[str]) -> ReplayBuffer:
    """Read :func:`save_expert_memory` output into a buffer of exactly its size."""
    with (
        open_bounded(path, "expert-memory file", ARRAY_LIMIT) as handle,
        np.load(handle, allow_pickle=False) as data,
    ):
        if str(data["format"]) != EXPERT_FORMAT:
            raise ValueError(f"{path}: not a URPlanner expert-memory file")
        arrays = {k: data[k] for k in _KEYS}
    n = len(arrays["rewards"])
    memory = ReplayBuffer(max(1, n), arrays["obs"].shape[1], arrays["actions"].shape[1])
    memory.add_many(*(arrays[k] for k in _KEYS))
    return memory


def respaced(path: np.ndarray, step: float) -> np.ndarray:
    """``path (T, dof)`` resampled at equal joint-space steps of ``step`` (∞-norm; the
    last one shorter): the same polyline, traversed at the action bound's full speed."""
    path = np.asarray(path, dtype=float)
    arc = np.r_[0.0, np.cumsum(np.abs(np.diff(path, axis=0)).max(axis=1))]
    if arc[-1] <= 0.0:
        return path[:1].copy()
    keep = np.r_[True, np.diff(arc) > 0.0]
    arc, path = arc[keep], path[keep]
    s = np.r_[np.arange(0.0, arc[-1], step), arc[-1]]
    return np.stack([np.interp(s, arc, path[:, j]) for j in range(path.shape[1])], axis=1)


def corrective_rows(
    env: ReachEnv,
    memory: ReplayBuffer,
    rng: np.random.Generator,
    copies: int = 3,
    noise_steps: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(s, a)`` pairs to clone from EM's demonstrations, with noisy corrective copies.

    Each demonstration of EM (its rows share one goal) is first traversed at full speed:
    its configurations are :func:`respaced` at ``max_joint_step``, so every action but the
    last has a joint at the bound, and its end is held (one row with action 0). Fewer,
    consistent steps leave μ_BC fewer decisions to get wrong than the demonstrations'
    irregular spacing (an RRTConnect path resampled to N_D waypoints).

    Behaviour cloning learns the demonstrated states only, so a small error of μ_BC leads
    to states no demonstration visited and the errors compound (DART, Laskey et al. 2017:
    inject noise into the demonstrations and label the disturbed states with the expert's
    correction). Each of ``copies`` disturbs every row's configuration by Gaussian noise of
    a standard deviation drawn uniformly in ``[0, noise_steps · max_joint_step]`` (within
    the joint bounds) and labels it with the action toward the demonstration's next
    configuration, ``clip((q_{t+1} − q̃) / max_joint_step, −1, 1)``, under the row's own
    goal. Only states whose segments overlap no expanded box are kept. Returns
    ``(obs, actions)``.
    """
    if copies < 0 or noise_steps < 0:
        raise ValueError("corrective_rows: copies and noise_steps must be >= 0")
    obs, actions, _, next_obs, _ = memory.gather(np.arange(memory.size()))
    dof, step = env.action_dim, env.max_joint_step
    goals = env.goal_poses(obs)
    low, high = env.joint_bounds
    changed = np.any(np.diff(goals.reshape(len(goals), -1), axis=0) != 0.0, axis=1)
    starts = np.flatnonzero(np.r_[True, changed])
    ends = np.r_[starts[1:], len(goals)]
    out_obs, out_act = [], []
    for a, b in zip(starts, ends, strict=True):
        demo = np.concatenate([obs[a:b, :dof], next_obs[b - 1 : b, :dof]]).astype(float)
        path = respaced(demo, step)
        targets = np.concatenate([path[1:], path[-1:]])  # the end is held
        for k in range(copies + 1):
            q = path
            if k:
                sigma = rng.uniform(0.0, noise_steps, size=(len(path), 1)) * step
                q = np.clip(path + rng.standard_normal(path.shape) * sigma, low, high)
            ev = env.evaluate(q, goals[a])
            free = ~ev.collided
            out_obs.append(ev.obs[free].astype(obs.dtype))
            act = np.clip((targets - q) / step, -1.0, 1.0)
            out_act.append(act[free].astype(actions.dtype))
    return np.concatenate(out_obs), np.concatenate(out_act)
