"""The LMPC as a suite controller (registered name "lmpc"): a setpoint, a schedule or the demand, tracked."""

from __future__ import annotations

import numpy as np

from baselines.lmpc.mpc import Lmpc
from baselines.lmpc.options import LmpcOptions, option_names
from baselines.lmpc.setpoint_range import check_setpoint
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.options import check_keys
from benchmark.scenarios import Scenario
from benchmark.units import STEPS_PER_DAY

CONTROLLER_OPTIONS = ("setpoint_mol_s", "setpoint_schedule", "preview")


class LmpcController:
    """The LMPC as a suite controller (registered name "lmpc").

    Options: ``setpoint_mol_s`` (a constant product setpoint; default the scenario's demand, i.e. "steady
    state with LMPC") or ``setpoint_schedule`` (96 values, one per interval); ``preview`` (default False: the
    LMPC holds the current interval's setpoint over its horizon; True shows it the schedule ahead, so it moves
    early); plus every LmpcOptions field (e.g. ``backend = "cvxpy"``).
    """

    name = "lmpc"

    def __init__(self, config: ControllerConfig) -> None:
        opts = dict(config.options)
        check_keys(opts, (*CONTROLLER_OPTIONS, *option_names()), "lmpc controller")
        self.params = config.params
        setpoint = opts.pop("setpoint_mol_s", None)
        schedule = opts.pop("setpoint_schedule", None)
        self.preview = opts.pop("preview", False)
        if not isinstance(self.preview, bool):  # "false" is a true string, not a False
            raise ValueError(f"lmpc controller option preview = {self.preview!r}: expected true or false")
        if setpoint is not None and schedule is not None:
            raise ValueError("give either setpoint_mol_s or setpoint_schedule, not both")
        self.setpoint = None if setpoint is None else float(setpoint)
        self.schedule = None if schedule is None else np.asarray(schedule, dtype=float)
        sched = self.schedule
        if sched is not None and (sched.shape != (STEPS_PER_DAY,) or not np.isfinite(sched).all()):
            raise ValueError(f"setpoint_schedule must hold {STEPS_PER_DAY} finite values, got shape {sched.shape}")
        for sp in [self.setpoint] if self.schedule is None else self.schedule:
            if sp is not None:
                check_setpoint(sp, self.params)
        self.options = LmpcOptions.from_mapping(opts)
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
