"""Configuration of the actor-critic family: DDPG, TD3, E3AC and APE2 on each (Sec. IV).

Every algorithm is one :class:`AgentConfig`; :func:`algorithm_config` builds the named
variants. Defaults are Table I.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

#: How the K critics' targets are formed.
TARGET_RULES = ("own", "min", "mean")
#: Names accepted by :func:`algorithm_config`.
ALGORITHMS = ("ddpg", "td3", "e3ac", "ape2")


@dataclass(frozen=True)
class AgentConfig:
    """One actor-critic algorithm (defaults: Table I and Sec. VII-A).

    Attributes:
        name: label used in metrics and policy files (e.g. ``APE2:5C``).
        critics: K, the number of critics (one batched ensemble).
        target_rule: bootstrap target of critic k: ``own`` = its own target critic
            Q'_k (Eq. 4.7, DDPG), ``min`` = min over target critics (TD3), ``mean`` = their
            average (E3AC, our reading of "the average Q for evaluation").
        actor_q: Q used for the actor gradient: ``first`` (TD3 uses Q_1) or ``mean``
            (Q_LTR, Eq. 4.10).
        policy_delay: actor/target updates every this many critic updates (TD3: 2).
        target_noise: std of target-policy smoothing noise (TD3), 0 = off.
        target_noise_clip: clip of that noise.
        exploration_noise: std of the Gaussian noise added to the actor's action when
            APE2's enhanced exploration is off.
        ape2: enable enhanced action exploration + hybrid policy evaluation (Eqs. 4.2–4.6)
            and the hybrid critic loss (Eq. 4.8).
        noise_scales: σ_m of Eq. 4.2, one per M.
        noise_repeats: N of Eq. 4.2 (perturbations per noise scale).
        eta_horizon: T of η = clip(t_c / T, 0, 1) (Table I: 2e5).
        horizon: H of the immediate return R_IR (Eq. 4.4; Table I: 1).
        omega1, omega2: weights of the hybrid critic loss (Eq. 4.8; Table I: 0.6, 0.1).
        gamma: discount ξ (Table I: 0.98).
        tau: soft target update rate (Table I: 0.01).
        lr_actor, lr_critic: Adam learning rates (Table I: 1e-3).
        batch_size: B (Table I: 64).
        memory_capacity: replay capacity (Table I: 6e4).
        hidden: hidden layer widths (Sec. VII-A: 256, 256).
        warmup_steps: interactions before the first update.
        updates_per_step: gradient updates per environment interaction.
        anchor: β of the transfer anchor: with a base policy (``init_from``), the actor
            loss is ``−Q/mean|Q| + β_t ‖μ(s) − μ_base(s)‖²`` (the TD3+BC form, with the
            frozen base actor's action as the target), ``β_t = β (1 − t_c /
            anchor_updates)`` down to 0, so the adapted actor leaves the base only where
            the critics, fitted to the new cell, show a better action. 0 = off; without a
            base policy it is always off, so the default (0.5) only shapes transfer runs.
            On the default scene lowered 10 cm, validation at episodes 25/50/75 was
            0.97/0.97/0.90 with 0.5 and 0.83/0.90/0.43 with 0.1 (20k-update decay).
        anchor_updates: updates over which β_t falls linearly to 0.
    """

    name: str = "DDPG"
    critics: int = 1
    target_rule: str = "own"
    actor_q: str = "mean"
    policy_delay: int = 1
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    exploration_noise: float = 0.2
    ape2: bool = False
    noise_scales: tuple[float, ...] = (0.1, 0.4)
    noise_repeats: int = 3
    eta_horizon: float = 2e5
    horizon: int = 1
    omega1: float = 0.6
    omega2: float = 0.1
    gamma: float = 0.98
    tau: float = 0.01
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    batch_size: int = 64
    memory_capacity: int = 60_000
    hidden: tuple[int, ...] = field(default=(256, 256))
    warmup_steps: int = 256
    updates_per_step: int = 1
    anchor: float = 0.5
    anchor_updates: int = 100_000

    def __post_init__(self) -> None:
        if self.critics < 1:
            raise ValueError("AgentConfig.critics must be >= 1")
        if self.target_rule not in TARGET_RULES:
            raise ValueError(f"AgentConfig.target_rule must be one of {TARGET_RULES}")
        if self.actor_q not in ("first", "mean"):
            raise ValueError("AgentConfig.actor_q must be 'first' or 'mean'")
        if self.policy_delay < 1 or self.horizon < 1 or self.noise_repeats < 1:
            raise ValueError("AgentConfig.policy_delay, horizon, noise_repeats must be >= 1")
        if not 0.0 < self.gamma < 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError("AgentConfig.gamma must be in (0, 1) and tau in (0, 1]")
        if not 0.0 <= self.omega1 <= 1.0 or self.omega2 < 0.0:
            raise ValueError("AgentConfig.omega1 must be in [0, 1] and omega2 >= 0")
        if self.batch_size < 1 or self.memory_capacity < self.batch_size:
            raise ValueError("AgentConfig.memory_capacity must be >= batch_size >= 1")
        if self.anchor < 0 or self.anchor_updates < 1:
            raise ValueError("AgentConfig.anchor must be >= 0 and anchor_updates >= 1")
        if self.eta_horizon <= 0 or any(s <= 0 for s in self.noise_scales):
            raise ValueError("AgentConfig.eta_horizon and noise_scales must be > 0")

    @property
    def candidates(self) -> int:
        """M × N + 1 action candidates per state (Eq. 4.2)."""
        return len(self.noise_scales) * self.noise_repeats + 1


def algorithm_config(algo: str, critics: int | None = None, **overrides: object) -> AgentConfig:
    """The named algorithm as a configuration of the one actor-critic core.

    ``ddpg`` (K=1), ``td3`` (K=2, min target, delayed actor, target smoothing), ``e3ac``
    (K=5, mean target, mean-Q actor), and ``ape2`` on the base chosen by ``critics``:
    1 → APE2:1C on DDPG, 2 → APE2:2C on TD3, otherwise APE2:KC on E3AC.
    """
    algo = algo.lower()
    if critics is not None and (isinstance(critics, bool) or critics < 1):
        raise ValueError(f"critics must be >= 1 (None: the algorithm's default), got {critics}")
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm '{algo}': choose one of {', '.join(ALGORITHMS)}")
    base_name = {"ddpg": "ddpg", "td3": "td3", "e3ac": "e3ac"}.get(algo)
    if algo == "ape2":
        k = 5 if critics is None else critics
        base_name = "ddpg" if k == 1 else "td3" if k == 2 else "e3ac"
    k = critics
    if base_name == "ddpg":
        cfg = AgentConfig(name="DDPG", critics=1, target_rule="own", actor_q="mean")
    elif base_name == "td3":
        cfg = AgentConfig(
            name="TD3",
            critics=2,
            target_rule="min",
            actor_q="first",
            policy_delay=2,
            target_noise=0.2,
        )
    else:
        cfg = AgentConfig(name="E3AC", critics=5, target_rule="mean", actor_q="mean")
    if k is not None and algo != "ape2":
        cfg = replace(cfg, critics=k)
    if algo == "ape2":
        cfg = replace(cfg, critics=cfg.critics if k is None else k, ape2=True, actor_q="mean")
        cfg = replace(cfg, name=f"APE2:{cfg.critics}C")
    elif k is not None:
        cfg = replace(cfg, name=f"{cfg.name}:{cfg.critics}C")
    return replace(cfg, **overrides) if overrides else cfg
