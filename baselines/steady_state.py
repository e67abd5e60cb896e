"""The reference every saving is measured against: the scenario's operating point held all day.

By default that is the economic steady state at demand (the cheapest constant operation, sump holdup included),
so a saving against it is pure price response; a scenario with ``operating_point = "nominal"`` holds the seed
paper's nominal point instead.
"""

from __future__ import annotations

import numpy as np

from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.episode import initial_state
from benchmark.options import check_keys
from benchmark.plant import steady_state
from benchmark.scenarios import Scenario

OPTIONS = ("n_mac_mol_s", "xi_tur")


class SteadyStateController:
    """Holds the steady state the episode starts from, producing exactly the demand.

    Options ``n_mac_mol_s`` and ``xi_tur`` (both or neither) instead hold the steady state at that air flow and
    turbine split, with ``xi_top`` chosen so that the product equals the demand (sump at M_S0).
    """

    name = "steady_state"

    def __init__(self, config: ControllerConfig) -> None:
        check_keys(config.options, OPTIONS, "steady_state")
        given = [name for name in OPTIONS if name in config.options]
        if given and len(given) != len(OPTIONS):
            raise ValueError(f"steady_state options {', '.join(OPTIONS)} go together; got only {given[0]}")
        self.params = config.params
        self.column_inputs = tuple(float(config.options[n]) for n in OPTIONS) if given else None
        self._inputs: np.ndarray | None = None

    def reset(self, scenario: Scenario) -> None:
        if self.column_inputs is None:
            _, self._inputs = initial_state(self.params, scenario)
            return
        n_mac, xi_tur = self.column_inputs
        xi_top = 1.0 - scenario.demand_mol_s / ((1.0 - xi_tur) * n_mac)
        _, self._inputs = steady_state(self.params, n_mac, xi_tur, xi_top, demand_mol_s=scenario.demand_mol_s,
                                       tank_mol=scenario.initial_tank_mol)

    def act(self, observation: Observation) -> Action:
        return Action(inputs=self._inputs.copy())
