"""The reference every saving is measured against: the scenario's operating point held all day.

By default that is the economic steady state at demand (the cheapest constant operation, sump holdup included),
so a saving against it is pure price response; a scenario with ``operating_point = "nominal"`` holds the seed
paper's nominal point instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.episode import initial_state
from benchmark.options import options_from_mapping
from benchmark.plant import steady_state
from benchmark.scenarios import Scenario


@dataclass(frozen=True)
class SteadyStateOptions:
    """``n_mac_mol_s`` and ``xi_tur``, both or neither: hold the steady state at that air flow and turbine split
    instead of the scenario's operating point (``xi_top`` chosen so that the product equals the demand)."""

    n_mac_mol_s: float | None = None
    xi_tur: float | None = None

    def __post_init__(self) -> None:
        if (self.n_mac_mol_s is None) != (self.xi_tur is None):
            given = "n_mac_mol_s" if self.xi_tur is None else "xi_tur"
            raise ValueError(f"n_mac_mol_s and xi_tur go together; got only {given}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> SteadyStateOptions:
        return options_from_mapping(cls, options, "steady_state")


class SteadyStateController:
    """Holds the steady state the episode starts from, producing exactly the demand, or the steady state its
    options name (`SteadyStateOptions`, sump at M_S0)."""

    name = "steady_state"

    def __init__(self, config: ControllerConfig) -> None:
        options = SteadyStateOptions.from_mapping(config.options)
        self.params = config.params
        self.column_inputs = (None if options.n_mac_mol_s is None
                              else (float(options.n_mac_mol_s), float(options.xi_tur)))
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
