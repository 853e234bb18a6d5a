"""The parameterized space of a scene and the reaching MDP (Sec. II–III)."""

from urplanner_core.env.reach_env import EnvConfig, Evaluation, ReachEnv, StepResult
from urplanner_core.env.space import (
    densify,
    first_collision,
    in_collision,
    overlaps,
    path_is_free,
    uoar_reward,
)

__all__ = [
    "EnvConfig",
    "Evaluation",
    "ReachEnv",
    "StepResult",
    "densify",
    "first_collision",
    "in_collision",
    "overlaps",
    "path_is_free",
    "uoar_reward",
]
