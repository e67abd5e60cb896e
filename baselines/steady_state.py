"""The reference every saving is measured against: constant nominal inputs, production equal to demand."""

from __future__ import annotations

import numpy as np

from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.plant import NOMINAL_INPUTS, steady_state
from benchmark.scenarios import Scenario


class SteadyStateController:
    """Holds the steady state whose product flow equals the scenario's demand.

    Options: ``n_mac_mol_s`` and ``xi_tur`` (default nominal); ``xi_top`` is chosen so that the product equals
    the demand, and the drain balances the sump, so the plant stays exactly at rest.
    """

    name = "steady_state"

    def __init__(self, config: ControllerConfig) -> None:
        self.params = config.params
        self.n_mac = float(config.options.get("n_mac_mol_s", NOMINAL_INPUTS["n_mac_mol_s"]))
        self.xi_tur = float(config.options.get("xi_tur", NOMINAL_INPUTS["xi_tur"]))
        self._inputs: np.ndarray | None = None

    def reset(self, scenario: Scenario) -> None:
        vapour = (1.0 - self.xi_tur) * self.n_mac
        xi_top = 1.0 - scenario.demand_mol_s / vapour
        _, self._inputs = steady_state(
            self.params, self.n_mac, self.xi_tur, xi_top, demand_mol_s=scenario.demand_mol_s,
            tank_mol=scenario.initial_tank_mol,
        )

    def act(self, observation: Observation) -> Action:
        if self._inputs is None:
            raise RuntimeError("SteadyStateController.act called before reset")
        return Action(inputs=self._inputs.copy())
