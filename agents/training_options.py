"""The RL agents' keys of an experiment's ``[training]`` table: what `agents.training.Sb3Trainer` reads beside the
suite's own keys (`benchmark.experiment.TrainingSpec`: steps, eval_every, bound, train_days, validation_days), and
what their action, algorithm and demonstration options must agree with (`check_action_options`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from agents.actions import check_agent_action
from agents.demonstrations import DemonstrationOptions, check_demonstrations
from agents.observations import EnvOptions
from agents.sb3 import DEFAULT_ALGO, algorithm_class, check_action_kind
from benchmark.options import options_from_mapping

SAMPLING = ("opportunity", "uniform")
_TABLES = ("algo_kwargs", "reward", "env", "lmpc", "demonstrations")


@dataclass(frozen=True)
class Sb3TrainingOptions:
    """``algo`` any SB3 algorithm (TD3 default); ``preset`` "tuned" (the table of `agents.sb3`) or "sb3" (SB3's
    defaults); ``algo_kwargs`` single SB3 constructor arguments over the preset; ``reward`` the reward's kind and
    weights (`agents.rewards`); ``env`` observation and action options (`agents.observations.EnvOptions`);
    ``lmpc`` the RL-LMPC's LMPC options; ``demonstrations`` training days the price-rank rule plays into the replay
    buffer first (`agents.demonstrations`); ``sampling`` "opportunity" (over-sample days with more to gain) or
    "uniform".

    The tables stay as the file gives them (a training's identity holds them so); `Sb3Trainer.check` reads each
    with its own options class before any cell runs, and `agents.training.train` when it trains.
    """

    algo: str = DEFAULT_ALGO
    preset: str = "tuned"
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    reward: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)
    lmpc: dict[str, Any] = field(default_factory=dict)
    demonstrations: dict[str, Any] = field(default_factory=dict)
    sampling: str = "opportunity"

    def __post_init__(self) -> None:
        for name in _TABLES:
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"[training] {name} must be a table, got {getattr(self, name)!r}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> Sb3TrainingOptions:
        return options_from_mapping(cls, options, "[training]")


def check_action_options(agent: str, algo: str, options: EnvOptions, demo: DemonstrationOptions,
                         steps: int, algo_kwargs: Mapping[str, Any]) -> None:
    """What the action options must agree with, before anything is built: the agent (its actions, the guard), the
    algorithm (discrete or continuous), and the demonstrations (`agents.demonstrations.check_demonstrations`)."""
    check_agent_action(agent, options)
    check_action_kind(algo, options.action == "levels")
    check_demonstrations(agent, algorithm_class(algo).__name__, options, demo, steps, algo_kwargs)
