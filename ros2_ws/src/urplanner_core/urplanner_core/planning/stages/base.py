"""What a stage is: a source of candidates for one request, and what it sees of it.

A stage (:class:`Stage`) yields :class:`Candidate` s, lazily: the pipeline finishes each
(:mod:`~urplanner_core.planning.finish`) before it asks for the next, and stops at the first
that passes, so a stage's later rollouts only run when its earlier candidates failed. A
stage reads the request through a :class:`StageContext` (the resolved request, the
policy's rollout planners, the clock and the learned deadline, the shared collision
checker) and writes nothing but notes into its ``attempts``.

:class:`LearnedStage` is the common form of the stages after the direct rollouts: one
attempt with each of the first rollout planners (``PipelineConfig.rollout_order``), as long
as the learned budget lasts; an attempt that answers ``None`` ends the stage.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np

from urplanner_core.agents.policy import Policy
from urplanner_core.clearance import ExactClearance
from urplanner_core.demonstrations import Demonstrations
from urplanner_core.env.segments import SegmentChecker
from urplanner_core.planning import interface
from urplanner_core.planning.config import PipelineConfig
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.request import Resolved
from urplanner_core.planning.stages.aims import nominal_goal, proxy_goal
from urplanner_core.planning.terminal import TerminalConfig
from urplanner_core.scene.scene import Scene

#: The policy name of the classical fallback's answers.
FALLBACK_NAME = "rrtconnect"


@dataclass(frozen=True)
class Candidate:
    """One candidate answer of a stage, for the finishers.

    Attributes:
        label: names it in the response's ``attempts`` (e.g. ``urplanner:default+via``).
        result: the planner's path, or its failure.
        terminal: the terminal stage's settings for this path; ``None`` for a complete
            classical path (the fallback's), which gets no terminal stage and no shortcut.
        policy_used: the response's ``policy_used`` when this candidate answers.
    """

    label: str
    result: interface.PlanResult
    terminal: TerminalConfig | None
    policy_used: str

    @property
    def learned(self) -> bool:
        """A learned candidate: the terminal stage and the shortcut finish it."""
        return self.terminal is not None


@dataclass
class StageContext:
    """One request as the stages see it (built by the pipeline per request).

    Attributes:
        scene: the workcell.
        config: the pipeline's settings at the start of the request.
        request: the validated request.
        clock: the pipeline's clock (s; ``time.perf_counter`` unless injected).
        t0: the request's start on ``clock``.
        deadline: the request's end (``t0 + timeout``).
        learned_deadline: no learned rollout starts after this (see ``learned_budget``).
        rng: the request's generator (first rollouts, stages after them, fallback).
        segments: the scene's parameterized-space segment checker.
        exact: the scene's exact clearance (shared by the request threads).
        policy: the policy's name (``None``: no policy for this scene, no learned stage).
        policy_object: the policy itself (``None`` with ``policy``).
        planners: the policy's ``(actor, ape2)`` rollout planners (``None`` with ``policy``).
        attempts: one line per candidate tried; stages add notes.
        last_status: the status of the last classical plan (the answer's error code).
        goal_joins: the terminal stage's goal-configuration joins tried so far (at most
            :data:`~urplanner_core.planning.finish.JOIN_TRIES` per request).
        demos: the policy's demonstrations (``POLICIES/<policy>/demos.npz``; ``None``:
            none), for the ``demos`` stage.
    """

    scene: Scene
    config: PipelineConfig
    request: Resolved
    clock: Callable[[], float]
    t0: float
    deadline: float
    learned_deadline: float
    rng: np.random.Generator
    segments: SegmentChecker
    exact: ExactClearance
    policy: str | None = None
    policy_object: Policy | None = None
    planners: tuple[interface.Planner, interface.Planner] | None = None
    attempts: list[str] = field(default_factory=list)
    last_status: interface.PlanStatus = interface.PlanStatus.PLANNING_FAILED
    goal_joins: int = 0
    demos: Demonstrations | None = None

    @property
    def terminal(self) -> TerminalConfig:
        """The terminal stage's settings of this request's candidates."""
        return self.config.terminal_settings

    @property
    def firsts(self) -> list[tuple[interface.Planner, np.random.Generator]]:
        """The first rollout planners (``rollout_order``) with the request's generator."""
        if self.planners is None:
            return []
        actor, ape2 = self.planners
        by_name = {"actor": actor, "ape2": ape2}
        return [(by_name[name], self.rng) for name in self.config.rollout_order]

    def learned_time_left(self) -> float:
        """Seconds until the learned deadline (<= 0: no learned rollout starts)."""
        return self.learned_deadline - self.clock()

    def widened(self, aim: np.ndarray | None) -> TerminalConfig:
        """The terminal settings for rollouts aimed at ``aim`` instead of the goal
        (``None``: the goal itself): the capture radius grows by ``aim``'s offset."""
        cfg = self.terminal
        if aim is None:
            return cfg
        offset = float(np.linalg.norm(aim[:3, 3] - self.request.base_T_goal[:3, 3]))
        return dataclasses.replace(cfg, capture_radius=cfg.capture_radius + offset)

    @cached_property
    def proxy(self) -> np.ndarray | None:
        """The goal's proxy when the ``proxy`` stage is on (``None``: none or off)."""
        if not self.config.on("proxy") or self.policy_object is None:
            return None
        return proxy_goal(
            self.scene, self.policy_object, self.request.base_T_goal, self.config.proxy_max_offset
        )

    @cached_property
    def upright(self) -> np.ndarray | None:
        """The goal's nominal-orientation pose when the ``nominal`` stage is on."""
        if not self.config.on("nominal") or self.policy_object is None:
            return None
        return nominal_goal(
            self.scene, self.policy_object, self.request.base_T_goal, self.config.proxy_max_offset
        )

    def aim(self, form: str) -> tuple[np.ndarray, TerminalConfig] | None:
        """Where the later learned legs aim and their terminal settings: ``"goal"``, the
        goal or (``proxy`` on) its proxy; ``"nominal"``, the upright pose (``None`` when
        there is none)."""
        if form == "nominal":
            upright = self.upright
            return None if upright is None else (upright, self.widened(upright))
        proxy = self.proxy
        return (self.request.base_T_goal if proxy is None else proxy), self.widened(proxy)

    def rollout(
        self,
        planner: interface.Planner,
        target: np.ndarray,
        q_from: np.ndarray,
        rng: np.random.Generator,
        since: float,
    ) -> interface.PlanResult:
        """A rollout of ``planner`` from ``q_from`` to ``target`` with the learned budget
        left after ``since`` (at least 1 ms)."""
        timeout = max(self.learned_deadline - since, 1e-3)
        return planner.plan(self.scene, target, q_from, rng, timeout)

    def failed(self, message: str, t0: float) -> interface.PlanResult:
        """A failed leg of a stage begun at ``t0``."""
        return interface.PlanResult(
            None, message, self.clock() - t0, interface.PlanStatus.PLANNING_FAILED
        )

    def joined(
        self, leg: JointPath, planner: interface.Planner, tag: str, t0: float, *parts: np.ndarray
    ) -> interface.PlanResult:
        """The waypoints ``parts`` stacked into one path of ``planner`` named ``+tag``."""
        elapsed = self.clock() - t0
        path = JointPath(leg.joint_names, np.vstack(parts), f"{planner.name}+{tag}", elapsed)
        return interface.PlanResult(path, "", elapsed)


class Stage(Protocol):
    """A source of candidates (one module of :mod:`urplanner_core.planning.stages`).

    Attributes:
        name: the stage's name (``PipelineConfig.stages`` switches the optional ones).
    """

    name: str

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """This stage's candidates for the request, yielded one at a time."""
        ...


class LearnedStage(ABC):
    """A stage of one attempt per first rollout planner (see the module docstring).

    Subclasses set ``name`` and ``aim_form`` and define :meth:`attempt`; the label of a
    candidate is ``{planner}+{name}`` (``+nominal`` added for legs aimed at the upright
    pose).
    """

    name = ""
    #: ``"goal"`` (or its proxy) or ``"nominal"`` (see :meth:`StageContext.aim`).
    aim_form = "goal"

    def __init__(self, aim: str = "goal") -> None:
        if aim not in ("goal", "nominal"):
            raise ValueError(f"{type(self).__name__}: aim must be 'goal' or 'nominal'")
        self.aim_form = aim

    @property
    def suffix(self) -> str:
        """The label's suffix after the planner's name."""
        return self.name + ("+nominal" if self.aim_form == "nominal" else "")

    @property
    def key(self) -> str:
        """The stage's key in the chain (:func:`~urplanner_core.planning.chain.stage_key`):
        its suffix."""
        return self.suffix

    @abstractmethod
    def attempt(
        self,
        ctx: StageContext,
        planner: interface.Planner,
        rng: np.random.Generator,
        target: np.ndarray,
    ) -> interface.PlanResult | None:
        """One candidate of ``planner`` toward ``target``; ``None`` ends the stage."""

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """One candidate per first rollout planner while the learned budget lasts."""
        aimed = ctx.aim(self.aim_form)
        if aimed is None or ctx.policy is None:
            return
        target, terminal = aimed
        for planner, rng in ctx.firsts:
            if ctx.clock() >= ctx.learned_deadline:
                return
            result = self.attempt(ctx, planner, rng, target)
            if result is None:
                return
            yield Candidate(f"{planner.name}+{self.suffix}", result, terminal, ctx.policy)
