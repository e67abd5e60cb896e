"""Small controllers used by the runner tests (registered through experiment files or register_controller)."""

from __future__ import annotations

import time

import numpy as np

from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.scenarios import Scenario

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

    def reset(self, scenario: Scenario) -> None:
        return None

    def act(self, observation: Observation) -> Action:
        if observation.step == self.fail_at:
            raise RuntimeError("controller blew up on purpose")
        return Action(inputs=OVERPRODUCING_INPUTS.copy())


class NanController(Raiser):
    name = "nan"

    def act(self, observation: Observation) -> Action:
        return Action(inputs=np.full(4, np.nan))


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
