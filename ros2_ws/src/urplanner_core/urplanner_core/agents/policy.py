"""Policy files: a trained actor (+ critics) with everything needed to use it safely.

A policy file is a ``torch.save`` of plain containers and tensors only, so it loads with
``torch.load(path, weights_only=True)`` (no pickled code). Keys:

``format`` ("urplanner-policy"), ``version`` (int), ``algorithm`` (e.g. "APE2:5C"),
``agent_config`` (dict of the AgentConfig fields), ``env_config`` (dict of the EnvConfig
fields), ``robot`` (name), ``joint_names`` (list), ``scene`` (name), ``scene_hash``
(``Scene.content_hash``), ``position_tolerance``/``orientation_tolerance`` (m, rad),
``max_joint_step`` (rad, the action bound), ``obs_dim``/``act_dim``, ``obs_offset``/
``obs_scale`` (tensors: the observation normalization), ``actor``/``critics`` (state dicts),
``metadata`` (dict of strings/numbers: episodes, seed, training time, success rates);
optional ``hybrid`` (policies trained with the BC hybrid of Eq. 5.5: ``bc`` (μ_BC state
dict), ``hidden``, ``phi``, ``n_d``; see :class:`~urplanner_core.agents.bc.HybridPolicy`,
which the learned planner applies at rollout as the trainer did).

Loading validates the contents, not only the keys: every tensor finite (a NaN weight is
refused, not rolled out), ``obs_scale`` nonzero, ``act_dim`` the number of joints, the
tolerances and ``max_joint_step`` finite and positive. ``scene`` is only a name (``urplanner
eval`` looks it up among the shipped scenes, never as a path). :meth:`Policy.
check_scene` also refuses a file whose ``max_joint_step`` is not the action bound its
rollout uses in the scene (``env_config.max_joint_step``, else the scene's, which the scene
hash covers).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.bc import HybridPolicy
from urplanner_core.agents.config import AgentConfig
from urplanner_core.env.reach_env import EnvConfig
from urplanner_core.safe_io import POLICY_LIMIT, InputFileError, open_bounded, write_atomically
from urplanner_core.scene.scene import Scene

POLICY_FORMAT = "urplanner-policy"
POLICY_VERSION = 1


class PolicyError(ValueError):
    """A policy file is unreadable, corrupt, or does not belong to the given robot/scene."""


@dataclass(frozen=True)
class Policy:
    """A loaded policy: the agent (actor + critics) and its provenance."""

    agent: ActorCriticAgent
    agent_config: AgentConfig
    env_config: EnvConfig
    robot: str
    joint_names: tuple[str, ...]
    scene_name: str
    scene_hash: str
    position_tolerance: float
    orientation_tolerance: float
    max_joint_step: float
    metadata: dict[str, object]
    path: Path | None = None
    hybrid: HybridPolicy | None = None

    @property
    def name(self) -> str:
        """Display name: the file stem, else the algorithm."""
        return self.path.stem if self.path else self.agent_config.name

    def check_scene(self, scene: Scene) -> None:
        """Raise :class:`PolicyError` unless the policy was trained for this robot and scene."""
        if scene.robot.name != self.robot or tuple(scene.robot.joint_names) != self.joint_names:
            raise PolicyError(
                f"policy {self.name}: trained for robot '{self.robot}', scene uses "
                f"'{scene.robot.name}'"
            )
        if scene.content_hash != self.scene_hash:
            raise PolicyError(
                f"policy {self.name}: trained for scene '{self.scene_name}' "
                f"(hash {self.scene_hash[:12]}), not '{scene.name}' "
                f"(hash {scene.content_hash[:12]}); retrain or pick the matching scene"
            )
        step = self.env_config.max_joint_step or scene.max_joint_step
        if abs(step - self.max_joint_step) > 1e-9:
            raise PolicyError(
                f"policy {self.name}: records max_joint_step {self.max_joint_step} rad, but its "
                f"rollout in scene '{scene.name}' would step {step} rad (env_config "
                f"{self.env_config.max_joint_step}, scene {scene.max_joint_step}); the file "
                "is inconsistent: retrain"
            )


def _config_dict(cfg: object) -> dict[str, object]:
    out = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _config_from(cls: type, data: dict[str, object]) -> object:
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(names)
    if unknown:
        raise PolicyError(f"unknown {cls.__name__} fields: {', '.join(sorted(unknown))}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return cls(**values)


def save_policy(
    path: str | os.PathLike[str],
    agent: ActorCriticAgent,
    scene: Scene,
    env_config: EnvConfig,
    max_joint_step: float,
    metadata: dict[str, object] | None = None,
    hybrid: HybridPolicy | None = None,
) -> Path:
    """Write a policy file atomically (temp file + rename); returns the path.

    ``hybrid``: the BC hybrid the agent was trained under (stored under ``hybrid``).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": POLICY_FORMAT,
        "version": POLICY_VERSION,
        "algorithm": agent.config.name,
        "agent_config": _config_dict(agent.config),
        "env_config": _config_dict(env_config),
        "robot": scene.robot.name,
        "joint_names": list(scene.robot.joint_names),
        "scene": scene.name,
        "scene_hash": scene.content_hash,
        "position_tolerance": float(scene.position_tolerance),
        "orientation_tolerance": float(scene.orientation_tolerance),
        "max_joint_step": float(max_joint_step),
        "obs_dim": agent.obs_dim,
        "act_dim": agent.act_dim,
        "obs_offset": agent.normalizer.offset.clone(),
        "obs_scale": agent.normalizer.scale.clone(),
        "actor": agent.actor.state_dict(),
        "critics": agent.critics.state_dict(),
        "metadata": dict(metadata or {}),
    }
    if hybrid is not None:
        payload["hybrid"] = hybrid.state()
    return write_atomically(target, lambda tmp: torch.save(payload, tmp), "policy file")


def load_policy(path: str | os.PathLike[str], scene: Scene | None = None) -> Policy:
    """Load and validate a policy file; with ``scene``, also check it matches.

    Raises :class:`PolicyError` naming the file for a missing, truncated or corrupt file,
    one that is not a regular file or over 512 MiB (:mod:`urplanner_core.safe_io`), a
    wrong format/version, or a robot/scene mismatch.
    """
    source = Path(path)
    try:
        with open_bounded(source, "policy file", POLICY_LIMIT) as handle:
            data = torch.load(handle, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise PolicyError(f"{source}: policy file not found") from None
    except InputFileError as exc:
        raise PolicyError(str(exc)) from None
    except Exception as exc:  # torch raises many types for truncated/corrupt archives
        raise PolicyError(f"{source}: not a readable policy file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise PolicyError(f"{source}: not a URPlanner policy file")
    if data.get("version") != POLICY_VERSION:
        raise PolicyError(f"{source}: policy version {data.get('version')} is not supported")
    try:
        agent_cfg = _config_from(AgentConfig, data["agent_config"])
        env_cfg = _config_from(EnvConfig, data["env_config"])
        agent = ActorCriticAgent(
            int(data["obs_dim"]),
            int(data["act_dim"]),
            agent_cfg,
            obs_offset=np.asarray(data["obs_offset"]),
            obs_scale=np.asarray(data["obs_scale"]),
        )
        agent.actor.load_state_dict(data["actor"])
        agent.critics.load_state_dict(data["critics"])
        policy = Policy(
            agent=agent,
            agent_config=agent_cfg,
            env_config=env_cfg,
            robot=str(data["robot"]),
            joint_names=tuple(data["joint_names"]),
            scene_name=str(data["scene"]),
            scene_hash=str(data["scene_hash"]),
            position_tolerance=float(data["position_tolerance"]),
            orientation_tolerance=float(data["orientation_tolerance"]),
            max_joint_step=float(data["max_joint_step"]),
            metadata=dict(data.get("metadata", {})),
            path=source,
            hybrid=HybridPolicy.from_state(data["hybrid"]) if "hybrid" in data else None,
        )
    except PolicyError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PolicyError(f"{source}: malformed policy file ({exc})") from None
    _check_contents(source, data, policy)
    if scene is not None:
        policy.check_scene(scene)
    return policy


def _tensors(value: object, key: str) -> list[tuple[str, torch.Tensor]]:
    """Every tensor in nested dicts / lists, with its key path."""
    if isinstance(value, torch.Tensor):
        return [(key, value)]
    if isinstance(value, Mapping):
        return [t for k, v in value.items() for t in _tensors(v, f"{key}.{k}")]
    if isinstance(value, list | tuple):
        return [t for i, v in enumerate(value) for t in _tensors(v, f"{key}[{i}]")]
    return []


def _check_contents(source: Path, data: Mapping[str, object], policy: Policy) -> None:
    """Refuse a policy file whose values are not usable (see the module docstring)."""
    for key, tensor in _tensors(
        {k: data.get(k) for k in ("obs_offset", "obs_scale", "actor", "critics", "hybrid")}, ""
    ):
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise PolicyError(
                f"{source}: corrupt policy: {key.lstrip('.')} has {bad} non-finite values"
            )
    if bool((policy.agent.normalizer.scale == 0).any()):
        raise PolicyError(f"{source}: corrupt policy: obs_scale has zeros")
    if policy.agent.act_dim != len(policy.joint_names):
        raise PolicyError(
            f"{source}: corrupt policy: act_dim {policy.agent.act_dim} but "
            f"{len(policy.joint_names)} joint_names"
        )
    for name in ("position_tolerance", "orientation_tolerance", "max_joint_step"):
        value = getattr(policy, name)
        if not (math.isfinite(value) and value > 0):
            raise PolicyError(f"{source}: corrupt policy: {name} must be > 0, got {value}")


def load_policy_library(source: str | Path) -> tuple[dict[str, Policy], dict[str, str]]:
    """Policies of a ``.pt`` file or of every ``*.pt`` in a folder, by file stem.

    Returns the loaded policies and, for files that failed to load, the reason.
    """
    source = Path(source)
    files = sorted(source.glob("*.pt")) if source.is_dir() else [source]
    loaded: dict[str, Policy] = {}
    skipped: dict[str, str] = {}
    for path in files:
        try:
            loaded[path.stem] = load_policy(path)
        except PolicyError as exc:
            skipped[path.stem] = str(exc)
    return loaded, skipped
