"""Closed-loop simulation of one controller on one scenario day, recorded as a tidy trajectory."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass

import numpy as np
import pandas as pd

from benchmark.controller import Action, Controller, Observation
from benchmark.metrics import InventoryRates, cell_kpis
from benchmark.plant import (
    CONTROL_INTERVAL_S,
    INPUT_NAMES,
    SUMP_SHORTFALL_J_PER_MOL,
    SUMP_SURPLUS_J_PER_MOL,
    PlantParameters,
    PlantState,
    Stepper,
    check_inputs,
    evaluate_outputs,
    operating_point,
    plant_functions,
    target_calculator,
)
from benchmark.records import TRAJECTORY_COLUMNS
from benchmark.scenarios import Scenario
from benchmark.stop import STOP_REQUESTED
from benchmark.units import J_PER_MWH, STEPS_PER_DAY


@dataclass(frozen=True)
class EpisodeResult:
    trajectory: pd.DataFrame
    status: str  # "ok" or "failed"
    error: str | None
    wall_time_s: float


def initial_state(params: PlantParameters, scenario: Scenario) -> tuple[PlantState, np.ndarray]:
    """The scenario's operating point (economic by default) at its demand, with its tank level."""
    return operating_point(params, scenario.operating_point, scenario.demand_mol_s, scenario.initial_tank_mol)


def step_cost(price_per_mwh: float, p_net_w: float, dt_s: float) -> float:
    """Electricity cost of one interval [currency]: price [currency/MWh] · energy [MWh]."""
    return price_per_mwh * p_net_w * dt_s / J_PER_MWH


class PlayedController:
    """A controller as the episode plays it: the protocol's order and answers checked here, once for every
    controller, so none checks them itself. ``act`` before a ``reset`` that succeeded is refused; ``act`` must
    answer an `Action` of four finite plant inputs. `run_episode` plays every controller through it; a caller
    that drives a controller interval by interval (a test, a notebook) can wrap it the same way."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.name = getattr(controller, "name", type(controller).__name__)
        self._started = False

    def reset(self, scenario: Scenario) -> None:
        self._started = False  # a reset that raises leaves no day to act in
        self.controller.reset(scenario)
        self._started = True

    def act(self, observation: Observation) -> Action:
        if not self._started:
            raise RuntimeError(f"{self.name}: act called before reset (reset(scenario) starts the day)")
        action = self.controller.act(observation)
        if not isinstance(action, Action):
            raise TypeError(f"controller must return an Action, got {type(action).__name__}")
        inputs = np.asarray(action.inputs, dtype=float)
        if inputs.shape != (len(INPUT_NAMES),) or not np.all(np.isfinite(inputs)):
            raise ValueError(f"controller returned invalid plant inputs {inputs!r} (need 4 finite values)")
        return action


def run_episode(
    controller: Controller,
    scenario: Scenario,
    params: PlantParameters,
    stepper: Stepper | None = None,
    steps: int = STEPS_PER_DAY,
) -> EpisodeResult:
    """Play ``controller`` on ``scenario``; a controller or plant error fails the episode, keeping its rows."""
    stepper = stepper or Stepper(params, CONTROL_INTERVAL_S)
    state, inputs = initial_state(params, scenario)
    outputs = evaluate_outputs(params, state, inputs, scenario.demand_mol_s)
    rows: list[dict] = []
    played = PlayedController(controller)
    started = time.perf_counter()
    try:
        played.reset(scenario)
        for k in range(steps):
            if STOP_REQUESTED.is_set():
                raise KeyboardInterrupt
            observation = Observation(
                step=k,
                time_s=k * stepper.dt_s,
                outputs=outputs,
                state=state,
                previous_inputs=inputs,
                forecast=scenario.forecast(k, STEPS_PER_DAY + 48 - k),
            )
            t0 = time.perf_counter()
            action = played.act(observation)
            solve_time = time.perf_counter() - t0
            inputs = check_inputs(action.inputs, params)
            result = stepper.step(state, inputs, scenario.demand_mol_s)
            state, outputs = result.state, result.outputs  # the end of this interval is the next one's start
            rows.append(_row(k, stepper.dt_s, float(scenario.prices[k]), inputs, result, action, solve_time))
    except Exception as err:
        detail = "".join(traceback.format_exception_only(type(err), err)).strip()
        return EpisodeResult(_frame(rows), "failed", f"step {len(rows)}: {detail}", time.perf_counter() - started)
    return EpisodeResult(_frame(rows), "ok", None, time.perf_counter() - started)


def inventory_rates(params: PlantParameters, demand_mol_s: float, tank_mol: float) -> InventoryRates:
    """The plant's rates for valuing a day's end-of-day inventories (`benchmark.metrics.inventory_value`): the
    tank's from the economic steady state at the day's demand, the sump's from `benchmark.plant.economic`."""
    below, above = target_calculator(params, demand_mol_s, tank_mol).marginal_energies_j_per_mol()
    return InventoryRates(tank_surplus_j_per_mol=below, tank_shortfall_j_per_mol=above,
                          sump_surplus_j_per_mol=SUMP_SURPLUS_J_PER_MOL,
                          sump_shortfall_j_per_mol=SUMP_SHORTFALL_J_PER_MOL)


def initial_sump_mol(params: PlantParameters, scenario: Scenario) -> float:
    """The sump holdup the day starts from: the target of its end-of-day valuation."""
    start, _ = initial_state(params, scenario)
    return float(start.x[plant_functions(params).layout.sump])


def score_episode(trajectory: pd.DataFrame, scenario: Scenario, params: PlantParameters) -> dict[str, float]:
    """Per-cell KPIs of a complete day (`benchmark.metrics.cell_kpis`): the end-of-day inventories valued at the
    economic steady state's rates whatever the operating point (so adjusted costs compare across runs), at the
    scenario's inventory price statistic, the sump against the day's start."""
    return cell_kpis(trajectory, CONTROL_INTERVAL_S,
                     rates=inventory_rates(params, scenario.demand_mol_s, scenario.initial_tank_mol),
                     initial_sump_mol=initial_sump_mol(params, scenario), price_statistic=scenario.inventory_price)


def _row(k, dt_s, price, inputs, result, action: Action, solve_time: float) -> dict:
    out = result.outputs
    p_net = result.mean_power_w("net")
    row = {"step": k, "time_s": k * dt_s, "price": price}
    row.update(zip(INPUT_NAMES, (float(v) for v in inputs), strict=True))
    row.update(
        xi_liq=out["xi_liq"],
        impurity_ppm=out["impurity_ppm"],
        dt_irc_k=out["dt_irc_k"],
        n_tank_mol=out["n_tank_mol"],
        f_tank_mol_s=out["f_tank_mol_s"],
        product_mol_s=out["product_mol_s"],
        sump_holdup_mol=out["sump_holdup_mol"],
        # Powers are interval averages from the integrator's quadratures, so cost is exact energy · price.
        p_comp_w=result.mean_power_w("comp"),
        p_liq_w=result.mean_power_w("liq"),
        p_tur_w=result.mean_power_w("tur"),
        p_net_w=p_net,
        step_cost=step_cost(price, p_net, dt_s),
        solve_time_s=solve_time,
        solver_status=action.solver_status,
        solver_failed=bool(action.solver_failed),
        solved=bool(action.solved),
    )
    return row


def empty_trajectory() -> pd.DataFrame:
    return _frame([])


def _frame(rows: list[dict]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=list(TRAJECTORY_COLUMNS))
