"""Planner specs (``rrt``, ``rrtstar``, ``rrtconnect``, ``urplanner:POLICY``,
``urplanner-rollout:POLICY``) → planners.

``urplanner:POLICY`` answers as the planner service does with the fallback off (terminal
stage, shortcut, timing, exact check: the one definition of success);
``urplanner-rollout:POLICY`` is the policy's rollout alone, the paper's measure, for
comparison only.

A new planner family is one entry in :data:`FACTORIES`.
"""

from __future__ import annotations

from collections.abc import Callable

from urplanner_core.planning.interface import Planner


def _ompl(algorithm: str) -> Callable[[str, float | None], Planner]:
    def make(arg: str, time_limit: float | None) -> Planner:
        from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner

        if arg:
            raise ValueError(f"planner '{algorithm}' takes no argument (got '{arg}')")
        if time_limit is None:
            return OmplPlanner(OmplConfig(algorithm=algorithm))
        return OmplPlanner(OmplConfig(algorithm=algorithm, time_limit=time_limit))

    return make


def _urplanner(arg: str, time_limit: float | None) -> Planner:
    """``urplanner:POLICY``: a policy file path, or a name under ``models/policies``,
    answered through the service pipeline (fallback off)."""
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.planning.learned import resolve_policy_path
    from urplanner_core.planning.service_planner import ServicePlanner

    if not arg:
        raise ValueError("planner 'urplanner' needs a policy: urplanner:PATH_OR_NAME")
    return ServicePlanner(load_policy(resolve_policy_path(arg)))


def _urplanner_rollout(arg: str, time_limit: float | None) -> Planner:
    """``urplanner-rollout:POLICY``: the policy's rollout alone (within the scene's
    training tolerance, not timed): not what the service returns."""
    from urplanner_core.planning.learned import LearnedPlanner, resolve_policy_path

    if not arg:
        raise ValueError("planner 'urplanner-rollout' needs a policy: urplanner-rollout:PATH")
    planner = LearnedPlanner.from_file(str(resolve_policy_path(arg)))
    planner.name = f"urplanner-rollout:{planner.policy.name}"
    return planner


#: Family name → ``factory(argument after ':', time_limit or None)``.
FACTORIES: dict[str, Callable[[str, float | None], Planner]] = {
    "rrt": _ompl("rrt"),
    "rrtstar": _ompl("rrtstar"),
    "rrtconnect": _ompl("rrtconnect"),
    "urplanner": _urplanner,
    "urplanner-rollout": _urplanner_rollout,
}


def make_planner(spec: str, time_limit: float | None = None) -> Planner:
    """The planner named by ``spec``, e.g. ``rrtconnect`` or ``urplanner:POLICY``.

    Args:
        spec: family, optionally followed by ``:`` and its argument.
        time_limit: search budget (s) for planners that have one; ``None`` = their default.
    """
    family, _, arg = spec.strip().partition(":")
    if family not in FACTORIES:
        raise ValueError(f"unknown planner '{spec}'; known: {', '.join(FACTORIES)}")
    return FACTORIES[family](arg, time_limit)


def make_planners(specs: str, time_limit: float | None = None) -> list[Planner]:
    """Planners for a comma-separated list of specs, in order."""
    planners = [make_planner(s, time_limit) for s in specs.split(",") if s.strip()]
    if not planners:
        raise ValueError("no planner given")
    return planners
