"""The learned planner: roll a trained policy out in the parameterized space (IK-free).

Closed loop: observe, act, step — the same environment the policy was trained in — until
the TCP is within tolerance with no overlap on the way, or the step cap. ``select="ape2"``
scores the M×N+1 candidates of Eq. 4.2 by V_HPE at every step instead of executing μ(s)
alone (the rollouts the planner service retries with). The networks run as NumPy copies
(:class:`~urplanner_core.agents.inference.FrozenNets`): a rollout makes two small forward
passes per step, where torch's per-call cost would dominate.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from urplanner_core.agents.inference import FrozenNets
from urplanner_core.agents.policy import Policy, PolicyError, load_policy
from urplanner_core.env import kernels
from urplanner_core.env.reach_env import ReachEnv
from urplanner_core.env.segments import SegmentChecker
from urplanner_core.planning.interface import PlanResult, PlanStatus
from urplanner_core.planning.path import JointPath
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import Scene

SELECTIONS = ("actor", "ape2")


def resolve_policy_path(ref: str) -> Path:
    """A policy file: ``ref`` itself if it exists, else ``models/policies/<ref>.pt``."""
    path = Path(ref)
    if path.exists():
        return path
    shipped = models_dir() / "policies" / (ref if ref.endswith(".pt") else f"{ref}.pt")
    if shipped.exists():
        return shipped
    raise PolicyError(f"policy '{ref}' not found (neither a file nor {shipped})")


def _stalled_message(errors: list[float], stall_steps: int, progress: float = 0.0) -> str:
    by = f" by more than {1000 * progress:g} mm" if progress > 0 else ""
    return (
        f"no step came closer to the goal than {min(errors):.3f} m{by} in {stall_steps} "
        f"steps (step {len(errors) - 1})"
    )


class LearnedPlanner:
    """A :class:`~urplanner_core.planning.interface.Planner` over a trained policy."""

    ik_free = True
    platform_agnostic = True

    def __init__(
        self,
        policy: Policy,
        select: str = "actor",
        max_steps: int | None = None,
        capture_radius: float | None = None,
        compiled: bool = True,
        shield: bool = True,
        stall_steps: int = 0,
        stall_progress: float = 0.0,
    ) -> None:
        """Args:
        policy: the trained policy.
        select: ``actor`` (μ(s)) or ``ape2`` (V_HPE selection of the candidates).
        max_steps: step cap (``None`` = the policy's environment's).
        capture_radius: ``None``: a rollout succeeds only within the scene's tolerances
            (the policy's own success, what training measures). A radius (m): a rollout
            that does not get there still returns its path up to the collision-free state
            nearest the goal when that state is within the radius, for the planner
            service's terminal stage to finish (:mod:`urplanner_core.planning.terminal`).
        compiled: run μ(s) and APE2 rollouts (no BC hybrid, UOAR) as one compiled loop
            each (:func:`urplanner_core.env.kernels.actor_rollout`,
            :func:`~urplanner_core.env.kernels.ape2_rollout`).
        shield: with ``select="ape2"``, never take a candidate whose step overlaps an
            expanded box while another candidate's step is free: the best free one by
            V_HPE is taken instead (Eq. 4.6 blends the overlap penalty with the other
            rewards, so a candidate that crowds a wall can still win). On a generated
            cage cell (fresh seed, 20 calls per class) the APE2 rollout then answered
            jittered 16 and unseen5 15 calls where it had answered 12 and 11.
        stall_steps: with a ``capture_radius``, a rollout whose best state so far is within
            it stops once this many steps have not come closer to the goal (0: it runs to
            the goal, an overlap or the step cap); its answer is the same path, to the
            state nearest the goal. :meth:`plan` may set it per call
            (``PipelineConfig.rollout_stall_steps``).
        stall_progress: a step comes closer for the stall stop only when it lowers the
            best error so far by more than this (m): a policy that creeps towards the goal
            by a fraction of a millimetre a step, which the terminal stage covers in a few
            steps, stops too (``PipelineConfig.rollout_stall_progress``).
        """
        if capture_radius is not None and not capture_radius > 0:
            raise ValueError("capture_radius must be > 0 or None")
        if stall_steps < 0 or not stall_progress >= 0:
            raise ValueError("stall_steps and stall_progress must be >= 0")
        self.stall_steps = stall_steps
        self.stall_progress = float(stall_progress)
        self.capture_radius = capture_radius
        #: Run μ(s) rollouts as one compiled loop (``False``: step by step in Python, the
        #: definition the compiled loop is tested against).
        self.compiled = compiled
        self.shield = shield
        if select not in SELECTIONS:
            raise ValueError(f"select must be one of {SELECTIONS}, got '{select}'")
        # The networks are tiny: intra-op threads only add synchronization (~3 ms per layer
        # on a busy 2-core machine instead of ~20 µs).
        torch.set_num_threads(1)
        self.policy = policy
        self.nets = FrozenNets(policy.agent)
        self.select = select
        self.max_steps = max_steps
        self.name = f"urplanner:{policy.name}" + ("" if select == "actor" else f"+{select}")
        self.training_cost_s = policy.metadata.get("training_time_s")
        self._checker: tuple[Scene, SegmentChecker] | None = None
        #: The last rollout's environment, whose compiled constants the next one shares.
        self._last_env: ReachEnv | None = None

    def _segments(self, scene: Scene) -> SegmentChecker:
        """The compiled segment check of ``scene`` (built once per scene object; the
        start test, the same as :func:`~urplanner_core.env.space.in_collision`)."""
        cached = self._checker
        if cached is None or cached[0] is not scene:
            cached = (scene, SegmentChecker(scene))
            self._checker = cached
        return cached[1]

    @classmethod
    def from_file(cls, path: str, select: str = "actor") -> LearnedPlanner:
        """Load ``path`` (a policy file) into a planner."""
        return cls(load_policy(path), select)

    def plan(
        self,
        scene: Scene,
        base_T_goal: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None = None,
        stall_steps: int | None = None,
    ) -> PlanResult:
        """Roll the policy out from ``q_start (dof,)`` towards ``base_T_goal (4, 4)``
        (``stall_steps``: this rollout's stall stop, ``None``: the planner's)."""
        start_time = time.perf_counter()
        stall = self.stall_steps if stall_steps is None else int(stall_steps)
        if self.capture_radius is None:
            stall = 0  # the stall stop ends a rollout within the capture radius only
        self.policy.check_scene(scene)
        q_start = np.asarray(q_start, dtype=float)
        if q_start.shape != (scene.robot.dof,) or not scene.robot.within_limits(q_start):
            message = "start configuration is outside the joint limits"
            return self._failed(PlanStatus.START_INVALID, message, start_time)
        if self._segments(scene).collides(q_start[None])[0]:
            message = "start configuration overlaps an expanded obstacle"
            return self._failed(PlanStatus.START_INVALID, message, start_time)
        env = ReachEnv(scene, self.policy.env_config, rng)
        if self._last_env is not None:
            env.share_kernel_data(self._last_env)
        self._last_env = env
        obs = env.reset(base_T_goal=base_T_goal, q_start=q_start)
        if (
            self.compiled
            and self.select == "actor"
            and self.policy.hybrid is None
            and (env.config.obstacle_reward == "uoar")
        ):
            return self._compiled_rollout(scene, env, obs, start_time, stall)
        if (
            self.compiled
            and self.select == "ape2"
            and self.policy.hybrid is None
            and (env.config.obstacle_reward == "uoar")
        ):
            return self._compiled_ape2(scene, env, obs, rng, start_time, stall)
        return self._stepped_rollout(scene, env, obs, rng, timeout, start_time, stall)

    @property
    def _stall_radius(self) -> float:
        """The radius of the stall stop (m; -1: none)."""
        return -1.0 if self.capture_radius is None else float(self.capture_radius)

    def _failed(self, status: PlanStatus, message: str, start_time: float) -> PlanResult:
        return PlanResult(None, message, time.perf_counter() - start_time, status)

    def _path(self, scene: Scene, waypoints: np.ndarray, start_time: float) -> PlanResult:
        """The rollout's ``waypoints`` as this planner's answer."""
        elapsed = time.perf_counter() - start_time
        path = JointPath(scene.robot.joint_names, waypoints, self.name, elapsed)
        return PlanResult(path, "", path.planning_time)

    def _captured(
        self,
        scene: Scene,
        waypoints: list[np.ndarray] | np.ndarray,
        errors: list[float] | np.ndarray,
        why: str,
        start_time: float,
    ) -> PlanResult:
        """The path to the free state nearest the goal, if within the capture radius."""
        best = int(np.argmin(errors))
        if self.capture_radius is None or float(errors[best]) > self.capture_radius:
            return self._failed(PlanStatus.PLANNING_FAILED, why, start_time)
        path = JointPath(
            scene.robot.joint_names,
            np.array(waypoints[: best + 1]),
            self.name,
            time.perf_counter() - start_time,
        )
        return PlanResult(
            path, f"{why}; captured {errors[best]:.3f} m from the goal", path.planning_time
        )

    def _outcome(
        self,
        scene: Scene,
        q_path: np.ndarray,
        errs: np.ndarray,
        outcome: int,
        max_steps: int,
        start_time: float,
        stall: int = 0,
    ) -> PlanResult:
        """The answer of a compiled rollout's ``outcome`` (``kernels.ROLLOUT_*``)."""
        if outcome == kernels.ROLLOUT_REACHED:
            return self._path(scene, q_path, start_time)
        errors = errs.tolist()
        if outcome == kernels.ROLLOUT_COLLIDED:
            why = f"rollout overlapped an obstacle at step {len(q_path)}"
        elif outcome == kernels.ROLLOUT_STALLED:
            why = _stalled_message(errors, stall, self.stall_progress)
        else:
            why = f"goal not reached in {max_steps} steps (position error {errors[-1]:.3f} m)"
        return self._captured(scene, q_path, errs, why, start_time)

    def _compiled_rollout(
        self, scene: Scene, env: ReachEnv, obs: np.ndarray, start_time: float, stall: int
    ) -> PlanResult:
        """μ(s) alone: the whole loop compiled (the same steps, see kernels.actor_rollout)."""
        max_steps = self.max_steps or env.max_steps
        weights, biases = self.nets.actor_folded
        q_low, q_high = env.joint_bounds
        q_path, errs, outcome = kernels.actor_rollout(
            env.kernel_data,
            env.q,
            obs,
            env.base_T_goal,
            env.collided,
            max_steps,
            env.max_joint_step,
            q_low,
            q_high,
            weights,
            biases,
            stall,
            self._stall_radius,
            self.stall_progress,
        )
        return self._outcome(scene, q_path, errs, outcome, max_steps, start_time, stall)

    def _compiled_ape2(
        self,
        scene: Scene,
        env: ReachEnv,
        obs: np.ndarray,
        rng: np.random.Generator,
        start_time: float,
        stall: int,
    ) -> PlanResult:
        """APE2's selection, the whole loop compiled (kernels.ape2_rollout): the same steps
        as the Python loop, the perturbations of every step drawn up front from ``rng``
        (the same numbers the loop draws step by step)."""
        max_steps = self.max_steps or env.max_steps
        agent, nets = self.policy.agent, self.nets
        cfg = agent.config
        sigmas = np.repeat(np.asarray(cfg.noise_scales, dtype=float), cfg.noise_repeats)
        noise = rng.standard_normal((max_steps, len(sigmas), agent.act_dim))
        noise *= sigmas[None, :, None]
        q_low, q_high = env.joint_bounds
        q_path, errs, outcome = kernels.ape2_rollout(
            env.kernel_data,
            env.q,
            obs,
            env.base_T_goal,
            env.collided,
            env.max_joint_step,
            q_low,
            q_high,
            nets.actor_folded,
            (tuple(w for w, _ in nets.critics), tuple(b for _, b in nets.critics)),
            (nets.offset, nets.scale),
            noise,
            float(self.policy.metadata.get("eta", 1.0)),
            nets.config.horizon,  # as FrozenNets.select reads it in the Python loop
            self.shield,
            stall,
            self._stall_radius,
            self.stall_progress,
        )
        return self._outcome(scene, q_path, errs, outcome, max_steps, start_time, stall)

    def _stepped_rollout(
        self,
        scene: Scene,
        env: ReachEnv,
        obs: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None,
        start_time: float,
        stall: int,
    ) -> PlanResult:
        """The rollout step by step (APE2's selection, the BC hybrid, a timeout)."""
        max_steps = self.max_steps or env.max_steps
        agent, nets = self.policy.agent, self.nets
        eta = float(self.policy.metadata.get("eta", 1.0))
        waypoints = [env.q.copy()]
        errors = [float(env.evaluate(env.q[None]).position_error[0])]
        closest = (errors[0], 0)  # the best error so far and its step, for the stall stop
        for _ in range(max_steps):
            if timeout is not None and time.perf_counter() - start_time > timeout:
                message = f"rollout exceeded the {timeout:.3f} s timeout"
                return self._failed(PlanStatus.TIMED_OUT, message, start_time)
            raw = nets.policy(obs)
            # A policy trained with the BC hybrid (Eq. 5.5) executes and scores through it.
            hybrid = self.policy.hybrid
            if self.select == "ape2":
                actions = agent.candidates(raw, rng)
                peek = env.peek if hybrid is None else hybrid.peek(env.peek, obs, env.steps)
                best, value = nets.select(obs, actions, peek, eta)
                hit = env.peeked_collided() if self.shield and hybrid is None else None
                if hit is not None and hit[best] and not hit.all():
                    best = int(np.argmax(np.where(hit, -np.inf, value)))
                raw = actions[best]
            if hybrid is not None:
                raw = hybrid.action(obs, raw, env.steps)
            result = env.step(raw)
            obs = result.obs
            if result.collided:
                why = f"rollout overlapped an obstacle at step {env.steps}"
                return self._captured(scene, waypoints, errors, why, start_time)
            waypoints.append(env.q.copy())
            errors.append(result.position_error)
            if result.success:
                return self._path(scene, np.array(waypoints), start_time)
            if result.position_error < closest[0] - self.stall_progress:
                closest = (result.position_error, len(errors) - 1)
            elif (
                stall > 0
                and closest[0] <= self._stall_radius
                and len(errors) - 1 - closest[1] >= stall
            ):
                why = _stalled_message(errors, stall, self.stall_progress)
                return self._captured(scene, waypoints, errors, why, start_time)
        why = f"goal not reached in {max_steps} steps (position error {errors[-1]:.3f} m)"
        return self._captured(scene, waypoints, errors, why, start_time)
