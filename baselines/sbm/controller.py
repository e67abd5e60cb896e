"""The SBM controller: the scheduler's current setpoint, re-planned on a shrinking horizon, tracked by the LMPC."""

from __future__ import annotations

from baselines.lmpc import Lmpc, output_limits
from baselines.sbm import schedule as scheduling
from baselines.sbm.cache import cache_directory, sbm_model
from baselines.sbm.model import SbmModel
from baselines.sbm.options import SbmOptions
from baselines.sbm.schedule import Schedule, sump_return_floor
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.scenarios import Scenario
from benchmark.units import STEPS_PER_DAY


class SbmController:
    """SBM scheduler + LMPC (registered name "sbm"); options are SbmOptions fields, ``lmpc`` a sub-mapping.

    The price the scheduler sees is the observation's forecast for the remaining intervals of the day. Every
    interval the current setpoint of the latest plan goes to the LMPC (held over its horizon, as in the
    identification). It re-plans every ``replan_every`` intervals from the measured tank level and production,
    so SBM error does not pile up at the end. A failed plan is counted (solver_failed on that interval) and the
    previous plan, or the demand if there is none, stays in force.
    """

    name = "sbm"

    def __init__(self, config: ControllerConfig) -> None:
        self.params = config.params
        self.options = SbmOptions.from_mapping(config.options)
        self._cache_dir = str(cache_directory(self.options.cache_dir, config.store_path))
        self._lmpc: Lmpc | None = None
        self.model: SbmModel | None = None
        self.schedule: Schedule | None = None
        self.plans: list[Schedule] = []
        self._demand = float("nan")
        self._productions: list[float] = []
        self._setpoints: list[float] = []
        self._final_floor: tuple[int, float] | None = None

    def reset(self, scenario: Scenario) -> None:
        demand = float(scenario.demand_mol_s)
        if self._lmpc is None or (demand, scenario.operating_point) != (self._demand, self._lmpc.operating_point):
            self._lmpc = Lmpc(self.params, self.options.lmpc, demand, scenario.operating_point)
            self.model = sbm_model(self.params, self.options.lmpc, demand, self._cache_dir,
                                   scenario.operating_point)
            self._demand = demand
        self._lmpc.reset()
        self.schedule = None
        self.plans = []
        self._productions = []
        self._setpoints = []
        self._final_floor = None

    def _sump_return(self, start_sump_mol: float) -> tuple[int, float] | None:
        calculator = self._lmpc.calculator
        if calculator is None or self.options.terminal_sump_steps == 0:
            return None
        dt_floor = output_limits()["dt_irc_k"][0] + self.options.lmpc.dt_backoff_k
        floor = sump_return_floor(calculator, start_sump_mol, self.options.terminal_sump_tol_mol, dt_floor,
                                  self.model.production_range[0])
        return None if floor is None else (self.options.terminal_sump_steps, floor)

    def _histories(self, measured_production: float) -> tuple[list[float], list[float]]:
        order = self.model.order
        p_hist = ([measured_production] * order + self._productions)[-order:]
        s_hist = ([measured_production] * order + self._setpoints)[-order:]
        return p_hist, s_hist

    def act(self, observation: Observation) -> Action:
        step = observation.step
        measured = float(observation.outputs["product_mol_s"])  # production of the interval just finished
        if step > 0:
            self._productions.append(measured)
        else:
            self._final_floor = self._sump_return(float(observation.outputs["sump_holdup_mol"]))
        remaining = STEPS_PER_DAY - step
        plan_failed, plan_status, plan_time = False, "", 0.0
        if remaining > 0 and (self.schedule is None or step % self.options.replan_every == 0):
            p_hist, s_hist = self._histories(measured)
            tank = observation.outputs["n_tank_mol"]
            # Looked up on the module, so a patch of baselines.sbm.schedule.plan_schedule reaches it.
            plan = scheduling.plan_schedule(self.model, observation.forecast[:remaining], tank, p_hist, s_hist,
                                            self.options, start_step=step, final_setpoint_floor=self._final_floor)
            plan_time, plan_status = plan.solve_time_s, plan.status
            if plan.ok:
                self.schedule = plan
                self.plans.append(plan)
            else:
                plan_failed = True
        planned = self.schedule is not None and remaining > 0
        setpoint = self.schedule.setpoint_at(step) if planned else self._demand
        self._setpoints.append(setpoint)
        sol = self._lmpc.solve(observation.state, observation.previous_inputs, setpoint)
        status = sol.status if not plan_failed else f"schedule: {plan_status}; lmpc: {sol.status}"
        return Action(
            inputs=sol.inputs,
            solver_status=status,
            solver_failed=sol.failed or plan_failed,
            stats={"setpoint_mol_s": setpoint, "schedule_solve_time_s": plan_time,
                   "qp_time_s": sol.qp_time_s},
        )
