"""The LMPC as a suite controller (registered name "lmpc"): a setpoint, a schedule or the demand, tracked."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from baselines.lmpc.mpc import Lmpc
from baselines.lmpc.options import LmpcOptions, option_names
from baselines.lmpc.setpoint_range import check_setpoint
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.options import check_keys, options_from_mapping
from benchmark.scenarios import Scenario
from benchmark.units import STEPS_PER_DAY


@dataclass(frozen=True)
class LmpcControllerOptions:
    """The ``lmpc`` controller's options: ``setpoint_mol_s`` (a constant product setpoint; default the scenario's
    demand, i.e. "steady state with LMPC") or ``setpoint_schedule`` (96 values, one per interval); ``preview``
    (default False: the LMPC holds the current interval's setpoint over its horizon; True shows it the schedule
    ahead, so it moves early). Every other key of its table is an LmpcOptions field (e.g. ``backend = "cvxpy"``),
    gathered in ``lmpc``."""

    setpoint_mol_s: float | None = None
    setpoint_schedule: tuple[float, ...] | None = None
    preview: bool = False
    lmpc: LmpcOptions = field(default_factory=LmpcOptions)

    def __post_init__(self) -> None:
        if self.setpoint_mol_s is not None and self.setpoint_schedule is not None:
            raise ValueError("give either setpoint_mol_s or setpoint_schedule, not both")
        schedule = None if self.setpoint_schedule is None else np.asarray(self.setpoint_schedule, dtype=float)
        if schedule is not None and (schedule.shape != (STEPS_PER_DAY,) or not np.isfinite(schedule).all()):
            raise ValueError(f"setpoint_schedule must hold {STEPS_PER_DAY} finite values, got shape {schedule.shape}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> LmpcControllerOptions:
        """The table's own keys, and the rest as LmpcOptions: one flat table, so the unknown-key check lists
        both."""
        values = dict(options or {})
        own = [f.name for f in fields(cls) if f.name != "lmpc"]
        check_keys(values, (*own, *option_names()), "lmpc controller")
        if isinstance(values.get("setpoint_schedule"), list):  # a TOML array; the frozen options hold a tuple
            values["setpoint_schedule"] = tuple(values["setpoint_schedule"])
        lmpc = LmpcOptions.from_mapping({k: v for k, v in values.items() if k not in own})
        return options_from_mapping(cls, {**{k: values[k] for k in own if k in values}, "lmpc": lmpc},
                                    "lmpc controller")


class LmpcController:
    """The LMPC as a suite controller (registered name "lmpc"), options `LmpcControllerOptions`."""

    name = "lmpc"

    def __init__(self, config: ControllerConfig) -> None:
        options = LmpcControllerOptions.from_mapping(config.options)
        self.params = config.params
        self.preview = options.preview
        self.setpoint = None if options.setpoint_mol_s is None else float(options.setpoint_mol_s)
        self.schedule = (None if options.setpoint_schedule is None
                         else np.asarray(options.setpoint_schedule, dtype=float))
        for sp in [self.setpoint] if self.schedule is None else self.schedule:
            if sp is not None:
                check_setpoint(sp, self.params)
        self.options = options.lmpc
        self._lmpc: Lmpc | None = None
        self._key: tuple[float, str] | None = None
        self._demand: float | None = None

    def reset(self, scenario: Scenario) -> None:
        if self.setpoint is None and self.schedule is None:
            check_setpoint(scenario.demand_mol_s, self.params)
        key = (scenario.demand_mol_s, scenario.operating_point)
        if self._lmpc is None or self._key != key:
            self._lmpc = Lmpc(self.params, self.options, scenario.demand_mol_s, scenario.operating_point)
            self._key = key
            self._demand = scenario.demand_mol_s
        self._lmpc.reset()

    def setpoint_at(self, step: int) -> float | np.ndarray:
        if self.schedule is not None:
            k = min(step, len(self.schedule) - 1)
            return self.schedule[k:] if self.preview else float(self.schedule[k])
        return float(self._demand if self.setpoint is None else self.setpoint)

    def act(self, observation: Observation) -> Action:
        setpoint = self.setpoint_at(observation.step)
        sol = self._lmpc.solve(observation.state, observation.previous_inputs, setpoint)
        return Action(inputs=sol.inputs, solver_status=sol.status, solver_failed=sol.failed,
                      stats={"qp_time_s": sol.qp_time_s, "qp_iterations": float(sol.iterations)})
