"""The behaviour-cloned start of a training run (``urplanner train --bc-start``).

μ_BC is fitted to the expert memory's demonstrations, traversed at full speed and with
noisy corrective copies (:func:`~urplanner_core.diffusion.expert.corrective_rows`). With
``rounds`` > 0 it then asks the classical expert where it fails, as DAgger (Ross et al.
2011) asks the expert about the learner's own states: μ_BC is rolled out on training calls
(:class:`~urplanner_core.training.calls.CallSampler`, the cell's start mixture and goals);
from a few steps before each rollout's first overlap (or from where a rollout that ran out
of steps far from its goal ended) IK + RRTConnect plans to the call's goal, and each
verified plan joins the expert memory as a demonstration (so data compensation sees it
too). μ_BC is fitted again on the grown memory after every round.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from urplanner_core.agents.bc import BCPolicy, train_bc
from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.env.reach_env import ReachEnv
from urplanner_core.env.space import in_collision
from urplanner_core.scene.scene import Scene
from urplanner_core.training.calls import CallSampler

#: Noisy copies of each demonstration that μ_BC is fitted to besides the demonstration.
COPIES = 3
#: Rollouts of μ_BC per correction round.
ROLLOUTS = 40
#: Steps a correction starts before the rollout's first overlap.
BACKOFF = 5
#: A rollout that ends without overlap this close to its goal (m) needs no correction.
NEAR = 0.05
#: A demonstration's state with its TCP this close to its goal (m) shows its arrival posture.
ARRIVED = 0.01
#: Planning time of one correction (s).
PLAN_TIMEOUT = 5.0
#: Wall time of one round's corrections (s): later failures of the round get no plan.
ROUND_BUDGET_S = 90.0


@dataclass
class CloneReport:
    """What :func:`clone_expert` did (JSON values for the policy's metadata).

    Attributes:
        rows: ``(s, a)`` rows of the last fit.
        loss: mean MSE over the last fit's final 100 steps.
        rollouts: μ_BC rollouts per round; failed: those that did not reach their goal
            (per round); corrections: verified expert plans added (per round).
        transitions: rows the corrections added to the expert memory.
    """

    rows: int = 0
    loss: float = 0.0
    rollouts: int = 0
    failed: list[int] = field(default_factory=list)
    corrections: list[int] = field(default_factory=list)
    transitions: int = 0

    def to_dict(self) -> dict[str, object]:
        """Flat JSON values (lists as text) for the policy's metadata."""
        return {
            "bc_start_rows": self.rows,
            "bc_start_loss": self.loss,
            "bc_start_rollouts": self.rollouts,
            "bc_start_failed": ",".join(map(str, self.failed)),
            "bc_start_corrections": ",".join(map(str, self.corrections)),
            "bc_start_added_transitions": self.transitions,
        }


def fit_clone(
    env: ReachEnv,
    memory: ReplayBuffer,
    hidden: Sequence[int],
    steps: int,
    seed: int,
    copies: int = COPIES,
) -> tuple[BCPolicy, int, float]:
    """μ_BC of ``memory``'s demonstrations with corrective copies; ``(μ_BC, rows, loss)``."""
    from urplanner_core.diffusion.expert import corrective_rows

    obs, actions = corrective_rows(env, memory, np.random.default_rng([seed, 7]), copies)
    rows = ReplayBuffer(len(obs), env.obs_dim, env.action_dim)
    rows.add_many(obs, actions, np.zeros(len(obs)), obs, np.zeros(len(obs)))
    offset, scale = env.observation_normalization()
    bc, losses = train_bc(rows, offset, scale, hidden, steps=steps, seed=seed)
    return bc, len(obs), float(np.mean(losses[-100:]))


def rollout(env: ReachEnv, bc: BCPolicy, goal: np.ndarray, q_start: np.ndarray) -> tuple[
    bool, np.ndarray, int | None
]:
    """μ_BC from ``q_start`` toward ``goal`` in ``env``: ``(arrived, configurations (T+1,
    dof), index of the first overlapping configuration or None)``; ``arrived``: no overlap
    and the TCP ends within :data:`NEAR` of the goal (the service's terminal stage takes
    it from there)."""
    obs = env.reset(goal, q_start)
    path = [env.q.copy()]
    error = np.inf
    for _ in range(env.max_steps):
        result = env.step(bc.act(obs))
        obs = result.obs
        error = result.position_error
        path.append(env.q.copy())
        if result.collided:
            return False, np.array(path), len(path) - 1
        if result.success:
            break
    return bool(error <= NEAR), np.array(path), None


def goal_postures(env: ReachEnv, memory: ReplayBuffer) -> tuple[np.ndarray, np.ndarray]:
    """Where the expert memory's demonstrations arrive: ``(goal positions (n, 3),
    configurations (n, dof))`` of the rows whose next state has the TCP within
    :data:`ARRIVED` of its goal (positions in the base frame)."""
    dof = env.action_dim
    nxt = memory.gather(np.arange(memory.size()))[3]
    tcp, goal = nxt[:, dof : dof + 3], nxt[:, dof + 9 : dof + 12]
    end = np.linalg.norm(tcp - goal, axis=1) <= ARRIVED
    return goal[end], nxt[end, :dof]


def corrections(
    scene: Scene,
    env: ReachEnv,
    bc: BCPolicy,
    calls: CallSampler,
    rng: np.random.Generator,
    postures: tuple[np.ndarray, np.ndarray] | None = None,
    rollouts: int = ROLLOUTS,
    backoff: int = BACKOFF,
    timeout: float = PLAN_TIMEOUT,
    budget_s: float = ROUND_BUDGET_S,
) -> tuple[list[np.ndarray], int]:
    """Expert plans from where μ_BC's rollouts fail (module docstring): ``(verified joint
    paths, failed rollouts)``; no plan starts after ``budget_s``.

    With ``postures`` (:func:`goal_postures`) a correction ends in the goal configuration
    closest to the posture of the demonstration whose goal is nearest, so that corrections
    teach the demonstrations' way of arriving, not whichever IK solution lies nearest to
    the failure state; without, IK ranks by closeness to the correction's start.
    """
    import time

    from urplanner_core.diffusion.demos import (
        RRTCONNECT,
        _planner,
        is_verified,
        nearest_free_ik,
    )

    planner = _planner(scene, RRTCONNECT)
    have_postures = postures is not None and len(postures[0]) > 0
    paths: list[np.ndarray] = []
    failed = 0
    end = time.perf_counter() + budget_s
    for _ in range(rollouts):
        call = calls.sample(rng)
        reached, path, hit = rollout(env, bc, call.base_T_goal, call.q_start)
        if reached:
            continue
        failed += 1
        k = len(path) - 1 if hit is None else max(0, hit - backoff)
        while k > 0 and in_collision(scene, path[k][None])[0]:
            k -= 1
        left = min(timeout, end - time.perf_counter())
        if left <= 0 or in_collision(scene, path[k][None])[0]:
            continue
        if have_postures:
            assert postures is not None
            near = np.argmin(np.linalg.norm(postures[0] - call.base_T_goal[:3, 3], axis=1))
            q_goal = nearest_free_ik(scene, call.base_T_goal, postures[1][near], rng)
            if q_goal is None:
                continue
            result = planner.plan_to_configuration(scene, q_goal, path[k], rng, left)
        else:
            result = planner.plan(scene, call.base_T_goal, path[k], rng, left)
        if result.path is not None and is_verified(scene, result.path.positions):
            paths.append(np.asarray(result.path.positions, dtype=float))
    return paths, failed


def clone_expert(
    scene: Scene,
    env: ReachEnv,
    memory: ReplayBuffer,
    calls: CallSampler,
    hidden: Sequence[int],
    steps: int,
    seed: int,
    rounds: int = 0,
    report: Callable[[str], None] = lambda _text: None,
    deadline: float | None = None,
) -> tuple[BCPolicy, ReplayBuffer, CloneReport]:
    """μ_BC after ``rounds`` correction rounds; returns it, the expert memory grown by the
    corrections (``memory`` itself when none was added) and the report; ``report`` gets
    a line per fit and round. ``deadline`` (``time.time()``): a round starts only if its
    plans' budget (:data:`ROUND_BUDGET_S`) and a fit as long as the first end before it."""
    from urplanner_core.diffusion.expert import trajectory_transitions

    done = CloneReport()
    rng = np.random.default_rng([seed, 11])
    probe = ReachEnv(scene, env.config, np.random.default_rng([seed, 12]))

    def fitted() -> None:
        report(f"clone: mu_BC fitted to {done.rows} rows ({steps} steps, loss {done.loss:.3f})")

    started = time.time()
    bc, done.rows, done.loss = fit_clone(env, memory, hidden, steps, seed)
    fit_s = time.time() - started
    fitted()
    for k in range(rounds):
        if deadline is not None and time.time() + ROUND_BUDGET_S + fit_s > deadline:
            report(
                f"clone: {rounds - k} of {rounds} correction rounds skipped: the run "
                f"validates by its deadline, {max(deadline - time.time(), 0.0):.0f} s away"
            )
            break
        paths, failed = corrections(scene, probe, bc, calls, rng, goal_postures(env, memory))
        done.rollouts = ROLLOUTS
        done.failed.append(failed)
        done.corrections.append(len(paths))
        report(
            f"clone: correction round {k + 1}/{rounds}: {failed} of {ROLLOUTS} rollouts "
            f"failed, {len(paths)} verified RRTConnect plans added"
        )
        if not paths:
            break
        parts = [trajectory_transitions(probe, p) for p in paths]
        old = memory.gather(np.arange(memory.size()))
        new = [np.concatenate([o, *(getattr(p, key) for p in parts)])
               for o, key in zip(old, ("obs", "actions", "rewards", "next_obs", "dones"),
                                 strict=True)]
        done.transitions += len(new[1]) - memory.size()
        memory = ReplayBuffer(len(new[1]), env.obs_dim, env.action_dim)
        memory.add_many(*new)
        bc, done.rows, done.loss = fit_clone(env, memory, hidden, steps, seed)
        fitted()
    return bc, memory, done
