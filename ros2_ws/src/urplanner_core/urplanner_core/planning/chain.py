"""The order of the planning pipeline: candidate stages, then the response chain.

:func:`default_chain` alone knows the order (MoveIt 2's planning pipeline is the model: a
planner between ordered request and response adapters). The stages it lists are the
modules of :mod:`urplanner_core.planning.stages`; ``PipelineConfig.stages`` switches the
optional ones, so the service, the benches and the tests read the same list. Adding a stage
is one module there and one line here.
"""

from __future__ import annotations

from dataclasses import dataclass

from urplanner_core.planning.config import PipelineConfig
from urplanner_core.planning.finish import (
    ExactCheck,
    Finisher,
    Finishers,
    PoseCheck,
    ShortcutFinisher,
    TerminalFinisher,
    Timing,
)
from urplanner_core.planning.stages.base import Stage
from urplanner_core.planning.stages.demos import Demos
from urplanner_core.planning.stages.fallback import Fallback
from urplanner_core.planning.stages.home import Home
from urplanner_core.planning.stages.nominal import Nominal
from urplanner_core.planning.stages.proxy import Proxy
from urplanner_core.planning.stages.retreat import Retreat
from urplanner_core.planning.stages.rollouts import Rollouts
from urplanner_core.planning.stages.servo import Servo
from urplanner_core.planning.stages.via import Via


@dataclass(frozen=True)
class Chain:
    """The stages in the order tried and the response chain every candidate goes through."""

    stages: tuple[Stage, ...]
    finishers: Finishers

    @property
    def names(self) -> tuple[str, ...]:
        """The stages' names in order (``retreat`` once per distance)."""
        return tuple(stage.name for stage in self.stages)

    @property
    def keys(self) -> tuple[str, ...]:
        """The stages' keys in order (:func:`stage_key`), unique within a chain."""
        return tuple(stage_key(stage) for stage in self.stages)

    def ordered(self, keys: list[str]) -> tuple[Stage, ...]:
        """The stages whose keys are ``keys``, in that order (a stage whose key is not in
        ``keys`` is left out)."""
        by_key = {stage_key(stage): stage for stage in self.stages}
        return tuple(by_key[k] for k in keys if k in by_key)


def stage_key(stage: Stage) -> str:
    """A stage's key: its ``key`` attribute where it has one (the learned stages: their
    label suffix, e.g. ``via+nominal``, ``retreat 0.05``), else its ``name``. Stage
    evidence (:mod:`~urplanner_core.planning.evidence`) is recorded by key."""
    return str(getattr(stage, "key", stage.name))


def default_chain(config: PipelineConfig) -> Chain:
    """The service's chain for ``config`` (its optional ``stages`` only): the direct
    rollouts, the servo from the start, the fit's demonstrations, the proxy goal, the
    upright pose, then the legs (via the region's centre, from home, after backing off)
    toward the goal (or its proxy) and then toward the upright pose, and the classical
    fallback last."""
    on = config.on
    stages: list[Stage] = [Rollouts()]
    stages += [Servo()] if on("servo") else []
    stages += [Demos()] if on("demos") else []
    stages += [Proxy()] if on("proxy") else []
    stages += [Nominal()] if on("nominal") else []
    for aim in ("goal", "nominal") if on("nominal") else ("goal",):
        stages += [Via(aim)] if on("via") else []
        stages += [Home(aim)] if on("home") else []
        stages += [Retreat(d, aim) for d in config.retreat_distances] if on("retreat") else []
    stages.append(Fallback(config.fallback_time_limit))
    shaping: list[Finisher] = [TerminalFinisher()]
    shaping += [ShortcutFinisher()] if config.shortcut else []
    shaping.append(PoseCheck())
    return Chain(tuple(stages), Finishers(tuple(shaping), (Timing(), ExactCheck())))
