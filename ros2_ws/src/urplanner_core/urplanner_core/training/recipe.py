"""The training recipe of a sub-policy, named once (:data:`SUB_POLICY`).

Background sub-policies of the live planner (:mod:`~urplanner_core.library.auto_train`),
library builds (``train: sub-policy`` in a workcell file, :mod:`~urplanner_core.library.build`)
and the transfer bench train with these ``urplanner train`` options: one critic (APE2's
base), the obstacle-reward weight ζ = 5 (``EnvConfig.zeta``'s default is 1; the benches
default to this recipe's), 300 episodes, validated every 50 on 15 goals, one thread.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainRecipe:
    """``urplanner train`` options of a recipe (:meth:`args`).

    Attributes:
        critics: critics of APE2's base (``--critics``).
        zeta: obstacle-reward weight ζ (``--zeta``).
        episodes: training episodes (``--episodes``).
        eval_every: episodes between validations (``--eval-every``).
        eval_goals: goals of each validation (``--eval-goals``).
        threads: torch threads of the run (``--threads``; ``None``: the trainer's default).
    """

    critics: int = 1
    zeta: float = 5.0
    episodes: int = 300
    eval_every: int = 50
    eval_goals: int = 15
    threads: int | None = 1

    def __post_init__(self) -> None:
        if min(self.critics, self.episodes, self.eval_every, self.eval_goals) < 1:
            raise ValueError("TrainRecipe: critics, episodes, eval_every, eval_goals >= 1")
        if self.zeta < 0 or (self.threads is not None and self.threads < 1):
            raise ValueError("TrainRecipe: zeta >= 0 and threads >= 1")

    def args(self) -> tuple[str, ...]:
        """The options, as ``urplanner train`` takes them (numbers as their shortest text:
        a job's identity hashes these strings)."""
        out = [
            "--critics", str(self.critics), "--zeta", f"{self.zeta:g}",
            "--episodes", str(self.episodes), "--eval-every", str(self.eval_every),
            "--eval-goals", str(self.eval_goals),
        ]  # fmt: skip
        if self.threads is not None:
            out += ["--threads", str(self.threads)]
        return tuple(out)


#: The sub-policy recipe (module docstring).
SUB_POLICY = TrainRecipe()
#: Names a workcell file's ``train`` key may give instead of a list of options.
PRESETS: dict[str, TrainRecipe] = {"sub-policy": SUB_POLICY}
