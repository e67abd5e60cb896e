"""Small controllers used by the runner tests (registered through experiment files or register_controller)."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from benchmark.controller import Action, ControllerConfig, ControllerEntry, Observation
from benchmark.experiment import TrainingSpec
from benchmark.options import options_from_mapping
from benchmark.scenarios import Scenario, resolve_scenarios
from benchmark.training import TrainingCell, TrainingOutcome

# xi_top below nominal: more product than demand, all of it liquefied into the tank.
OVERPRODUCING_INPUTS = np.array([44.0, 0.05, 0.515, 1.1])


class OverProducer:
    name = "overproducer"

    def __init__(self, config: ControllerConfig) -> None:
        self.delay_s = float(config.options.get("delay_s", 0.0))

    def reset(self, scenario: Scenario) -> None:
        return None

    def act(self, observation: Observation) -> Action:
        if self.delay_s:
            time.sleep(self.delay_s)
        return Action(inputs=OVERPRODUCING_INPUTS.copy())


class Raiser:
    name = "raiser"

    def __init__(self, config: ControllerConfig) -> None:
        self.fail_at = int(config.options.get("fail_at", 3))
        self.message = str(config.options.get("message", "controller blew up on purpose"))

    def reset(self, scenario: Scenario) -> None:
        return None

    def act(self, observation: Observation) -> Action:
        if observation.step == self.fail_at:
            raise RuntimeError(self.message)
        return Action(inputs=OVERPRODUCING_INPUTS.copy())


class NanController(Raiser):
    name = "nan"

    def act(self, observation: Observation) -> Action:
        return Action(inputs=np.full(4, np.nan))


class Misbehaver(OverProducer):
    """At step 2 does what its option ``how`` says: "exit" (sys.exit(0)), "crash" (a segfault, as a native
    library's crash), "hang" (never returns), "os_exit" (os._exit(3))."""

    name = "misbehaver"

    def __init__(self, config: ControllerConfig) -> None:
        super().__init__(config)
        self.how = str(config.options.get("how", "exit"))

    def act(self, observation: Observation) -> Action:
        if observation.step == 2:
            import os
            import signal
            import sys

            if self.how == "exit":
                sys.exit(0)
            elif self.how == "crash":
                os.kill(os.getpid(), signal.SIGSEGV)
            elif self.how == "os_exit":
                os._exit(3)
            time.sleep(3600)
        return super().act(observation)


class InterruptSwallower(OverProducer):
    """Receives Ctrl-C at step 5 inside a 'solver' that swallows it, as CasADi's integrator and Ipopt do, and goes
    on as if its solve had failed."""

    name = "swallower"

    def act(self, observation: Observation) -> Action:
        if observation.step == 5:
            import os
            import signal

            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.1)  # the handler runs here
            except KeyboardInterrupt:
                return Action(inputs=OVERPRODUCING_INPUTS.copy(), solver_status="interrupted", solver_failed=True)
        return super().act(observation)


# --- a trained controller in one registry entry ----------------------------------------------------------------

STOP_NEXT_TRAINING = False  # a test sets it (in-process runs): the next training stops as Ctrl-C stops SB3's
FAIL_NEXT_TRAINING = False  # ... or fails with an error


@dataclasses.dataclass(frozen=True)
class ToyTrainingOptions:
    """The toy trainer's key of a [training] table: the air flow of seed 0's policy."""

    air_flow_mol_s: float = 43.0

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> ToyTrainingOptions:
        return options_from_mapping(cls, options, "toy [training]")


class ToyTrainer:
    """Trains in no time: the 'policy' is an air flow picked by the seed, the curve one evaluation per 100 steps.
    Validates on one 2023 day (or the spec's set), so the runner computes that day's references first."""

    options_class = ToyTrainingOptions

    def algo(self, options: ToyTrainingOptions) -> str:
        return "toy"

    def validation_scenarios(self, spec: TrainingSpec) -> list[Scenario]:
        return resolve_scenarios(spec.validation_days or "epex_da/2023-03-02")

    def train(self, cell: TrainingCell) -> TrainingOutcome:
        if not cell.references:
            raise ValueError("the runner hands every training its validation references")
        policy = json.dumps({"n_mac_mol_s": cell.options.air_flow_mol_s + 0.5 * cell.seed}).encode()
        steps = np.arange(0, cell.spec.steps + 1, 100)
        curve = pd.DataFrame({"timesteps": steps, "eval_return": -1.0 / (1.0 + steps),
                              "eval_capture_pct": np.linspace(-50.0, 10.0 + cell.seed, steps.size)})
        if FAIL_NEXT_TRAINING:
            raise RuntimeError("the toy trainer failed on purpose")
        meta = {"timesteps": cell.spec.steps, "best_timesteps": cell.spec.steps,
                "best_capture_pct": float(curve["eval_capture_pct"].iloc[-1]), "wall_time_s": 0.01,
                "references": [dataclasses.asdict(r) for r in cell.references]}
        return TrainingOutcome("toy", policy, meta, curve, interrupted=STOP_NEXT_TRAINING)


TOY_TRAINER = ToyTrainer()


class ToyPolicy(OverProducer):
    """Plays its trained air flow (over-producing into the tank)."""

    name = "toy_rl"

    def __init__(self, config: ControllerConfig) -> None:
        super().__init__(config)
        if config.policy is None:
            raise ValueError("toy_rl needs a trained policy")
        self.n_mac = float(json.loads(config.policy.policy)["n_mac_mol_s"])

    def act(self, observation: Observation) -> Action:
        inputs = OVERPRODUCING_INPUTS.copy()
        inputs[0] = self.n_mac
        return Action(inputs=inputs)


@dataclasses.dataclass(frozen=True)
class ToyOptions:
    delay_s: float = 0.0

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> ToyOptions:
        return options_from_mapping(cls, options, "toy_rl")


TOY_ENTRY = ControllerEntry("fixture_controllers:ToyPolicy", options_class="fixture_controllers:ToyOptions",
                            seeded=True, trainer="fixture_controllers:TOY_TRAINER")
