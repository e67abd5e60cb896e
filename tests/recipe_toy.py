"""Two controllers added as docs/architecture.md says ("How to add … A controller"), step by step: a factory and
its options class, registered by an experiment file (`tests/test_recipe.py`); the trained one with its trainer.

``hold`` holds an air flow all day (over-producing into the tank); ``learned`` holds the air flow its trainer
"learned" (a number picked by the seed), plus an offset.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from benchmark.controller import Action, ControllerConfig, ControllerEntry, Observation
from benchmark.experiment import TrainingSpec
from benchmark.options import options_from_mapping
from benchmark.scenarios import Scenario, resolve_scenarios
from benchmark.training import TrainingCell, TrainingOutcome

# Turbine split, reflux and drain of an over-producing operation; the air flow is the controllers' own.
_OTHER_INPUTS = (0.05, 0.515, 1.1)


@dataclass(frozen=True)
class HoldOptions:
    air_flow_mol_s: float = 44.0

    def __post_init__(self) -> None:
        if not 40.0 <= self.air_flow_mol_s <= 46.0:
            raise ValueError(f"air_flow_mol_s must be in [40, 46] mol/s, got {self.air_flow_mol_s!r}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> HoldOptions:
        return options_from_mapping(cls, options, "hold")


class HoldController:
    name = "hold"

    def __init__(self, config: ControllerConfig) -> None:
        self.air_flow_mol_s = HoldOptions.from_mapping(config.options).air_flow_mol_s

    def reset(self, scenario: Scenario) -> None:
        return None

    def act(self, observation: Observation) -> Action:
        return Action(inputs=np.array([self.air_flow_mol_s, *_OTHER_INPUTS]))


@dataclass(frozen=True)
class LearnedOptions:
    offset_mol_s: float = 0.0

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> LearnedOptions:
        return options_from_mapping(cls, options, "learned")


class LearnedController(HoldController):
    name = "learned"

    def __init__(self, config: ControllerConfig) -> None:
        if config.policy is None:
            raise ValueError("learned plays a trained policy")
        offset = LearnedOptions.from_mapping(config.options).offset_mol_s
        self.air_flow_mol_s = float(json.loads(config.policy.policy)["air_flow_mol_s"]) + offset


@dataclass(frozen=True)
class LearnerOptions:
    """The trainer's keys of a [training] table, beside the suite's (steps, eval_every, bound and the days)."""

    start_mol_s: float = 43.0

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> LearnerOptions:
        return options_from_mapping(cls, options, "learner [training]")


class Learner:
    options_class = LearnerOptions

    def algo(self, options: LearnerOptions) -> str:
        return "pick"

    def validation_scenarios(self, spec: TrainingSpec) -> list[Scenario]:
        return resolve_scenarios(spec.validation_days or "epex_da/2023-03-02")

    def train(self, cell: TrainingCell) -> TrainingOutcome:
        policy = json.dumps({"air_flow_mol_s": cell.options.start_mol_s + 0.5 * cell.seed}).encode()
        steps = np.arange(0, cell.spec.steps + 1, cell.spec.eval_every)
        curve = pd.DataFrame({"timesteps": steps, "eval_capture_pct": np.linspace(0.0, 10.0, steps.size)})
        return TrainingOutcome("pick", policy, {"timesteps": cell.spec.steps}, curve)


LEARNER = Learner()


# What a package declares under the entry-point group asu_dr_bench.controllers (tests/test_recipe.py).
HOLD_ENTRY = ControllerEntry("recipe_toy:HoldController", options_class="recipe_toy:HoldOptions")
