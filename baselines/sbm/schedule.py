"""The SBM scheduling NLP (Pyomo, solved by Ipopt): one production setpoint per remaining interval of the day.

SBM dynamics, tank balance with the demand, Table-1 tank path bounds, the terminal tank target as an exact soft
constraint, production bounds and ramp limits, impurity/dT_IRC limits through the static maps; objective
Σ price · P_net(production) · Δt.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyomo.environ as pyo
from pyomo.opt import check_optimal_termination

from baselines.lmpc import output_limits
from baselines.sbm.model import SbmModel, _poly
from baselines.sbm.options import SbmOptions
from benchmark.constraints import TERMINAL_TANK_MOL, path_constraint
from benchmark.plant import TargetCalculator
from benchmark.units import CONTROL_INTERVAL_S, J_PER_MWH


@dataclass(frozen=True)
class Schedule:
    """A plan from interval ``start_step`` to the end of the day, in the SBM's own prediction."""

    start_step: int
    setpoints: np.ndarray
    production: np.ndarray
    tank_mol: np.ndarray  # len(setpoints) + 1 values, from the measured level
    power_w: np.ndarray
    cost: float
    status: str
    ok: bool
    solve_time_s: float

    def setpoint_at(self, step: int) -> float:
        k = min(max(step - self.start_step, 0), len(self.setpoints) - 1)
        return float(self.setpoints[k])


def ipopt_solver():
    """Pyomo's Ipopt, preferring the executable next to this Python (where scripts/setup installs it)."""
    exe = Path(sys.prefix) / "bin" / "ipopt"
    solver = pyo.SolverFactory("ipopt", executable=str(exe)) if exe.is_file() else pyo.SolverFactory("ipopt")
    if not solver.available(exception_flag=False):
        raise RuntimeError("Ipopt executable for Pyomo not found: run scripts/setup")
    return solver


def schedule_model(model: SbmModel, prices, tank_mol: float, production_history, setpoint_history,
                   options: SbmOptions, final_setpoint_floor: tuple[int, float] | None = None
                   ) -> pyo.ConcreteModel:
    """The scheduling NLP (tank in kmol for scaling); histories are most recent last.

    ``final_setpoint_floor`` = (n, q): the last n setpoints of the horizon are at least q (the sump return).
    """
    prices = np.asarray(prices, dtype=float)
    n = len(prices)
    lo, hi = model.production_range
    tank = path_constraint("tank")
    tank_lo, tank_hi = tank.lower, tank.upper
    limits = output_limits()
    p_hist = [float(v) for v in production_history]
    s_hist = [float(v) for v in setpoint_history]
    kmol = 1e-3
    m = pyo.ConcreteModel("sbm_schedule")
    m.K = pyo.RangeSet(0, n - 1)
    m.T = pyo.RangeSet(0, n)
    start = float(np.clip(s_hist[-1], lo, hi))
    m.sp = pyo.Var(m.K, bounds=(lo, hi), initialize=start)
    m.p = pyo.Var(m.K, initialize=start)
    m.tank = pyo.Var(m.T, bounds=lambda _, t: (None, None) if t == 0 else (tank_lo * kmol, tank_hi * kmol),
                     initialize=tank_mol * kmol)
    m.tank[0].fix(tank_mol * kmol)
    m.dev_up = pyo.Var(bounds=(0.0, None), initialize=0.0)
    m.dev_down = pyo.Var(bounds=(0.0, None), initialize=0.0)

    def p_at(k):
        return m.p[k] if k >= 0 else p_hist[k]

    def sp_at(k):
        return m.sp[k] if k >= 0 else s_hist[k]

    m.dynamics = pyo.Constraint(m.K, rule=lambda _, k: m.p[k] == model.c
                                + sum(a * p_at(k - 1 - i) for i, a in enumerate(model.a))
                                + sum(b * sp_at(k - j) for j, b in enumerate(model.b)))
    m.balance = pyo.Constraint(m.K, rule=lambda _, k: m.tank[k + 1]
                               == m.tank[k] + (m.p[k] - model.demand_mol_s) * CONTROL_INTERVAL_S * kmol)
    m.ramp = pyo.Constraint(m.K, rule=lambda _, k: pyo.inequality(
        -options.ramp_mol_s, m.sp[k] - sp_at(k - 1), options.ramp_mol_s))
    log_imp_max = math.log(limits["impurity_ppm"][1])
    m.impurity = pyo.Constraint(m.K, rule=lambda _, k: _poly(model.log_impurity, m.p[k]) <= log_imp_max)
    dt_lo, dt_hi = limits["dt_irc_k"]
    m.dt_irc = pyo.Constraint(
        m.K, rule=lambda _, k: pyo.inequality(dt_lo, _poly(model.dt_irc, m.p[k]), dt_hi)
    )
    m.terminal = pyo.Constraint(expr=m.tank[n] - TERMINAL_TANK_MOL * kmol == m.dev_up - m.dev_down)
    if final_setpoint_floor is not None:
        count, floor = final_setpoint_floor
        for k in range(max(0, n - count), n):
            m.sp[k].setlb(max(lo, min(hi, floor)))
    energy = CONTROL_INTERVAL_S / J_PER_MWH  # W over one interval -> MWh
    m.cost = pyo.Expression(expr=sum(float(prices[k]) * model.power_w(m.p[k]) * energy for k in m.K))
    m.objective = pyo.Objective(
        expr=m.cost
        + options.terminal_weight / kmol * (m.dev_up + m.dev_down)
        + options.move_weight * sum((m.sp[k] - sp_at(k - 1)) ** 2 for k in m.K),
        sense=pyo.minimize,
    )
    return m


def plan_schedule(model: SbmModel, prices, tank_mol: float, production_history, setpoint_history,
                  options: SbmOptions, start_step: int = 0, final_setpoint_floor: tuple[int, float] | None = None
                  ) -> Schedule:
    """Solve the scheduling NLP; a failed solve returns ok=False (the caller keeps its previous plan)."""
    started = time.perf_counter()
    m = schedule_model(model, prices, tank_mol, production_history, setpoint_history, options,
                       final_setpoint_floor)
    solver = ipopt_solver()
    solver.options.update({"tol": options.ipopt_tol, "max_iter": options.ipopt_max_iter, "print_level": 0})
    try:
        results = solver.solve(m, tee=False, load_solutions=False)
    except (RuntimeError, ValueError) as err:  # Pyomo raises when the executable dies or writes no solution
        return _failed_schedule(start_step, f"ipopt error: {err}", time.perf_counter() - started)
    status = str(results.solver.termination_condition)
    if not check_optimal_termination(results):
        return _failed_schedule(start_step, f"ipopt {status}", time.perf_counter() - started)
    m.solutions.load_from(results)
    n = len(prices)
    return Schedule(
        start_step=start_step,
        setpoints=np.array([pyo.value(m.sp[k]) for k in range(n)]),
        production=np.array([pyo.value(m.p[k]) for k in range(n)]),
        tank_mol=np.array([pyo.value(m.tank[t]) for t in range(n + 1)]) * 1e3,
        power_w=np.array([pyo.value(model.power_w(m.p[k])) for k in range(n)]),
        cost=float(pyo.value(m.cost)),
        status=status,
        ok=True,
        solve_time_s=time.perf_counter() - started,
    )


def sump_return_floor(calculator: TargetCalculator, start_sump_mol: float, tol_mol: float, dt_floor_k: float,
                      lowest_mol_s: float) -> float | None:
    """Lowest setpoint from which every economic target down from the demand has its sump within ``tol_mol``
    of ``start_sump_mol`` and a ΔT_IRC the LMPC can hold (at least its backed-off floor ``dt_floor_k``: below
    it the LMPC trades the sump target for the ΔT margin); None if the demand's own target fails already."""
    floor = None
    for q in np.arange(calculator.demand_mol_s, lowest_mol_s - 1e-9, -calculator.GRID_MOL_S):
        target = calculator.outputs(float(q))
        if abs(target["sump_holdup_mol"] - start_sump_mol) > tol_mol or target["dt_irc_k"] < dt_floor_k:
            break
        floor = float(q)
    return floor


def _failed_schedule(start_step: int, status: str, solve_time_s: float) -> Schedule:
    empty = np.zeros(0)
    return Schedule(start_step, empty, empty, empty, empty, float("nan"), status, False, solve_time_s)
