"""Flags take their defaults and help from the config dataclasses (config_fields.py)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest

from urplanner_core.config_fields import field_default, field_docs, field_help
from urplanner_core.env.reach_env import EnvConfig
from urplanner_core.training import cli as train_cli
from urplanner_core.training.trainer import TrainConfig


@dataclass(frozen=True)
class _Config:
    """A config.

    Attributes:
        a: the first,
            continued.
        b, c: two at once.
        d: a factory.
    """

    a: int = 3
    b: float = 0.5
    c: str = "x"
    d: tuple[int, ...] = field(default_factory=lambda: (1, 2))
    e: int = 0


def test_docs_defaults_and_help():
    docs = field_docs(_Config)
    assert docs["a"] == "the first, continued." and docs["b"] == docs["c"] == "two at once."
    assert field_default(_Config, "d") == (1, 2) and field_default(_Config, "a") == 3
    assert field_help(_Config, "a") == "The first, continued."
    with pytest.raises(ValueError, match="no field 'zz'"):
        field_default(_Config, "zz")
    with pytest.raises(ValueError, match="not documented"):
        field_help(_Config, "e")


def test_train_flags_follow_the_dataclasses():
    sub = argparse.ArgumentParser().add_subparsers()
    train_cli.add_parser(sub)
    parser = sub.choices["train"]
    args = parser.parse_args(["--out", "x"])
    config = train_cli.train_config(args)
    defaults = TrainConfig(out=config.out)
    for name in ("algo", "critics", "episodes", "seed", "checkpoint_every", "eval_every",
                 "eval_goals", "threads", "expert_period", "expert_max", "stop_success"):
        assert getattr(config, name) == getattr(defaults, name), name
    assert config.env.zeta == EnvConfig().zeta and config.env.max_steps is None
    helps = {a.dest: a.help for a in parser._actions}
    assert helps["episodes"] == field_help(TrainConfig, "episodes")
    assert helps["zeta"].startswith("ζ of Eq. 3.10")
    assert parser.parse_args(["--out", "x", "--episodes", "7"]).episodes == 7
