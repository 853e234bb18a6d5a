"""DRL agents: one actor-critic core (DDPG, TD3, E3AC, APE2), replay memories, policy files.

The training loop that assembles them with the environment, validation and expert data is
:mod:`urplanner_core.training`.
"""

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.buffer import Batch, ReplayBuffer, expert_count, sample_mixed
from urplanner_core.agents.config import ALGORITHMS, AgentConfig, algorithm_config
from urplanner_core.agents.policy import Policy, PolicyError, load_policy, save_policy

__all__ = [
    "ALGORITHMS",
    "ActorCriticAgent",
    "AgentConfig",
    "Batch",
    "Policy",
    "PolicyError",
    "ReplayBuffer",
    "algorithm_config",
    "expert_count",
    "load_policy",
    "sample_mixed",
    "save_policy",
]
