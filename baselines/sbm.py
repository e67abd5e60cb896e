"""Top-down demand response: a scale-bridging model (SBM) scheduler handing production setpoints to the LMPC.

Identification: closed-loop step tests of the production setpoint across its range (the real plant stepped by
the shared Stepper, controlled by ``baselines.lmpc.Lmpc``) give a first- or second-order linear model of the
achieved production versus its setpoint, and static maps of net power, impurity and dT_IRC versus production
(least-squares polynomials; power with a hinge at the demand, where the liquefier starts). The result is
cached in-process and on disk, keyed by a hash of the plant parameters, the LMPC options, the demand and the
code version.

Scheduling: a Pyomo NLP over the remaining intervals of the day (shrinking horizon) chooses one production
setpoint per interval: SBM dynamics, tank balance with the demand, Table-1 tank path bounds, the terminal tank
target as an exact soft constraint, production bounds and ramp limits, impurity/dT_IRC limits through the
static maps; objective Σ price · P_net(production) · Δt. Solved by Ipopt via ``SolverFactory('ipopt')``. It
re-plans every ``replan_every`` intervals from the measured tank level and production, so SBM error does not
pile up at the end.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pyomo.environ as pyo
from pyomo.opt import check_optimal_termination

from baselines.lmpc import Lmpc, LmpcOptions, output_limits, product_range
from benchmark.constraints import TERMINAL_TANK_MOL, path_constraint
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.identity import code_version
from benchmark.options import options_from_mapping
from benchmark.plant import PlantParameters, Stepper, TargetCalculator
from benchmark.scenarios import Scenario
from benchmark.units import CONTROL_INTERVAL_S, J_PER_MWH, STEPS_PER_DAY

# Bump when the identification experiment or the model structure changes: old cache files are then ignored.
IDENTIFICATION_VERSION = 1
PROJECT_ROOT = Path(__file__).resolve().parents[1]
CACHE_ENV = "ASU_BENCH_CACHE"
# Width of the smooth hinge max(0, production - demand) in the power map [mol/s]: the plant's own liquefaction
# smoothing width, so the map has the plant's corner.
HINGE_WIDTH_MOL_S = 0.02
# Static maps are fitted on intervals this many or more intervals after a setpoint change (quasi steady).
SETTLED_AFTER = 2


def hinge(x, centre: float, width: float = HINGE_WIDTH_MOL_S):
    """Smooth max(0, x - centre); works on floats, arrays and Pyomo expressions.

    The formula of ``benchmark.plant.thermo.smooth_positive_part`` (the plant's liquefaction corner), written
    again because that one is CasADi's ``ca.sqrt``: it turns an array into a casadi.DM and refuses a Pyomo
    expression, and the SBM needs both (numpy for the fit, Pyomo for the schedule).
    """
    s = x - centre
    root = np.sqrt(s * s + width * width) if isinstance(s, float | np.ndarray) else pyo.sqrt(s * s + width**2)
    return 0.5 * (s + root)


def _poly(coeffs, x):
    """Σ c_i x^i (Horner form: short expressions for Pyomo too)."""
    result = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        result = result * x + c
    return result


# ----- the model --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SbmModel:
    """Closed-loop production dynamics and static maps identified from LMPC + plant.

    Dynamics (k = interval): p_k = Σ_i a_i p_{k-1-i} + Σ_j b_j sp_{k-j} + c.
    Maps: P_net [W] = Σ_i power_i p^i + power_hinge · hinge(p - demand); log(impurity ppm) = Σ_i imp_i p^i;
    dT_IRC [K] = Σ_i dt_i p^i. ``fit`` holds the fit statistics (R², RMS residuals, time constants).
    """

    demand_mol_s: float
    production_range: tuple[float, float]
    a: tuple[float, ...]
    b: tuple[float, ...]
    c: float
    power: tuple[float, ...]
    power_hinge: float
    log_impurity: tuple[float, ...]
    dt_irc: tuple[float, ...]
    fit: Mapping[str, float] = field(default_factory=dict)

    @property
    def order(self) -> int:
        return len(self.a)

    def time_constants_s(self) -> tuple[float, ...]:
        """Continuous time constants of the production dynamics' poles (0 for a pole at or below zero)."""
        poles = np.roots(np.concatenate([[1.0], -np.asarray(self.a)]))
        return tuple(
            float(-CONTROL_INTERVAL_S / np.log(abs(z))) if 0.0 < abs(z) < 1.0 else 0.0 for z in poles
        )

    def power_w(self, production):
        return _poly(self.power, production) + self.power_hinge * hinge(production, self.demand_mol_s)

    def impurity_ppm(self, production):
        return np.exp(_poly(self.log_impurity, np.asarray(production, dtype=float)))

    def simulate(self, setpoints, production_history, setpoint_history) -> np.ndarray:
        """Production over the setpoints; histories are most recent last (p_{-1}, ... and sp_{-1}, ...)."""
        p = list(np.asarray(production_history, dtype=float))
        sp_all = list(np.asarray(setpoint_history, dtype=float)) + list(np.asarray(setpoints, dtype=float))
        n_hist = len(setpoint_history)
        out = []
        for k in range(len(setpoints)):
            j = n_hist + k
            value = self.c + sum(a * p[-1 - i] for i, a in enumerate(self.a))
            value += sum(b * sp_all[j - i] for i, b in enumerate(self.b))
            p.append(value)
            out.append(value)
        return np.array(out)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fit"] = dict(self.fit)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SbmModel:
        tuples = ("production_range", "a", "b", "power", "log_impurity", "dt_irc")
        values = {k: tuple(v) if k in tuples else v for k, v in d.items()}
        return cls(**values)


# ----- identification ---------------------------------------------------------------------------------------
def identification_setpoints(lo: float, hi: float, demand: float) -> np.ndarray:
    """Setpoint sequence of the identification experiment: a staircase over the range, then ramps.

    Staircase: 13 levels (both ends, the demand and levels between), 8 intervals each, with steps of 0.6 to
    4.8 mol/s in both directions. Ramps: 2 mol/s per interval from the low to the high end and back, like the
    moves the scheduler makes.
    """
    fractions = (0.72, 1.0, 0.8, 0.4, 0.05, 0.0, 0.22, 0.55, 0.93, 0.64, 0.3, 0.13)
    levels = [lo + f * (hi - lo) for f in fractions] + [demand]
    stairs = np.repeat(levels, 8)
    ramp_up = np.minimum(np.arange(lo, hi + 2.0, 2.0), hi)
    ramps = np.concatenate([np.full(4, lo), ramp_up, np.full(4, hi), ramp_up[::-1], np.full(4, lo)])
    return np.concatenate([stairs, ramps])


def closed_loop_experiment(params: PlantParameters, lmpc: Lmpc, setpoints, stepper: Stepper | None = None
                           ) -> dict[str, np.ndarray]:
    """LMPC + plant from the LMPC's reference steady state under the setpoints (held per interval, no preview)."""
    stepper = stepper or Stepper(params, CONTROL_INTERVAL_S)
    state, inputs = lmpc.reference_state, lmpc.reference_inputs
    rows = []
    for sp in np.asarray(setpoints, dtype=float):
        sol = lmpc.solve(state, inputs, sp)
        inputs = sol.inputs
        result = stepper.step(state, inputs, lmpc.demand_mol_s)
        state = result.state
        out = result.outputs
        rows.append((sp, out["product_mol_s"], result.mean_power_w("net"), out["impurity_ppm"],
                     out["dt_irc_k"], out["sump_holdup_mol"], float(sol.failed)))
    data = np.array(rows)
    names = ("setpoint", "production", "p_net_w", "impurity_ppm", "dt_irc_k", "sump_holdup_mol", "failed")
    return {n: data[:, i] for i, n in enumerate(names)}


def fit_dynamics(setpoints: np.ndarray, production: np.ndarray, p0: float, sp0: float, order: int
                 ) -> tuple[tuple[float, ...], tuple[float, ...], float, float]:
    """Least-squares ARX fit p_k = Σ a_i p_{k-1-i} + Σ_{j<order} b_j sp_{k-j} + c; returns (a, b, c, rms)."""
    p = np.concatenate([np.full(order, p0), production])
    sp = np.concatenate([np.full(order, sp0), setpoints])
    n = len(production)
    cols = [p[order - 1 - i: order - 1 - i + n] for i in range(order)]
    cols += [sp[order - j: order - j + n] for j in range(order)]
    x = np.column_stack([*cols, np.ones(n)])
    theta, *_ = np.linalg.lstsq(x, production, rcond=None)
    rms = float(np.sqrt(np.mean((x @ theta - production) ** 2)))
    return tuple(theta[:order]), tuple(theta[order: 2 * order]), float(theta[-1]), rms


def _fit_map(basis: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float, float]:
    theta, *_ = np.linalg.lstsq(basis, target, rcond=None)
    resid = basis @ theta - target
    r2 = 1.0 - float(np.var(resid) / np.var(target)) if np.var(target) > 0 else 1.0
    return theta, r2, float(np.sqrt(np.mean(resid**2)))


def _settled_mask(setpoints: np.ndarray) -> np.ndarray:
    changed = np.concatenate([[True], setpoints[1:] != setpoints[:-1]])
    since = np.zeros(len(setpoints), dtype=int)
    for k in range(1, len(setpoints)):
        since[k] = 0 if changed[k] else since[k - 1] + 1
    return since >= SETTLED_AFTER


def identify_sbm(params: PlantParameters, lmpc_options: LmpcOptions, demand_mol_s: float,
                 operating_point: str = "economic") -> SbmModel:
    """Run the identification experiment and fit the SBM (uncached; ≈1-2 s)."""
    lmpc = Lmpc(params, lmpc_options, demand_mol_s, operating_point)
    lo, hi = product_range(params)
    sps = identification_setpoints(lo, hi, demand_mol_s)
    data = closed_loop_experiment(params, lmpc, sps)
    prod = data["production"]
    fits = {order: fit_dynamics(sps, prod, demand_mol_s, demand_mol_s, order) for order in (1, 2)}
    # Second order only if it explains clearly more (20 % lower one-step residual).
    order = 2 if fits[2][3] < 0.8 * fits[1][3] else 1
    a, b, c, rms = fits[order]
    settled = _settled_mask(sps)
    p = prod[settled]
    power_basis = np.column_stack([np.ones_like(p), p, p**2, hinge(p, demand_mol_s)])
    power, r2_power, rms_power = _fit_map(power_basis, data["p_net_w"][settled])
    cubic = np.column_stack([p**i for i in range(4)])
    log_imp, _, _ = _fit_map(cubic, np.log(data["impurity_ppm"][settled]))
    imp_resid = np.exp(cubic @ log_imp) - data["impurity_ppm"][settled]
    r2_imp = 1.0 - float(np.var(imp_resid) / np.var(data["impurity_ppm"][settled]))
    quad = cubic[:, :3]
    dt, r2_dt, rms_dt = _fit_map(quad, data["dt_irc_k"][settled])
    model = SbmModel(
        demand_mol_s=float(demand_mol_s), production_range=(lo, hi), a=a, b=b, c=c,
        power=tuple(power[:3]), power_hinge=float(power[3]), log_impurity=tuple(log_imp), dt_irc=tuple(dt),
    )
    sim = model.simulate(sps, [demand_mol_s] * order, [demand_mol_s] * order)
    fit = {
        "intervals": float(len(sps)),
        "dynamics_one_step_rms_mol_s": rms,
        "dynamics_simulation_rms_mol_s": float(np.sqrt(np.mean((sim - prod) ** 2))),
        "dynamics_simulation_max_mol_s": float(np.abs(sim - prod).max()),
        "first_order_one_step_rms_mol_s": fits[1][3],
        "second_order_one_step_rms_mol_s": fits[2][3],
        "power_r2": r2_power, "power_rms_w": rms_power,
        "impurity_r2": r2_imp, "impurity_rms_ppm": float(np.sqrt(np.mean(imp_resid**2))),
        "dt_irc_r2": r2_dt, "dt_irc_rms_k": rms_dt,
        "lmpc_failures": float(data["failed"].sum()),
    }
    for i, tau in enumerate(model.time_constants_s()):
        fit[f"time_constant_{i + 1}_s"] = tau
    return SbmModel(**{**asdict(model), "fit": fit})


# ----- caching ----------------------------------------------------------------------------------------------
def cache_key(params: PlantParameters, lmpc_options: LmpcOptions, demand_mol_s: float,
              operating_point: str = "economic") -> str:
    payload = {
        "params": repr(params),
        "lmpc": asdict(lmpc_options),
        "demand_mol_s": float(demand_mol_s),
        "operating_point": operating_point,
        "identification": IDENTIFICATION_VERSION,
        # The suite's code version, not a hash of the identification's own sources: those span benchmark.plant,
        # benchmark.constraints, benchmark.units and baselines.lmpc, and a narrower list goes stale silently when
        # a dependency moves; the price of the wider hash is a re-identification (seconds) after unrelated edits.
        "code": code_version(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:24]


def cache_directory(option: str = "", store_path: str | None = None) -> Path:
    """The option if given, else $ASU_BENCH_CACHE, else cache/ next to the result store in use, else
    results/cache/ under the project root."""
    if option:
        return Path(option)
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    return Path(store_path).resolve().parent / "cache" if store_path else PROJECT_ROOT / "results" / "cache"


@cache
def sbm_model(params: PlantParameters, lmpc_options: LmpcOptions, demand_mol_s: float, cache_dir: str = "",
              operating_point: str = "economic") -> SbmModel:
    """The identified SBM, from the in-process cache, the on-disk cache or a fresh identification."""
    key = cache_key(params, lmpc_options, demand_mol_s, operating_point)
    path = cache_directory(cache_dir) / f"sbm-{key}.json"
    if path.is_file():
        try:
            return SbmModel.from_dict(json.loads(path.read_text()))
        except (ValueError, TypeError, KeyError):
            pass  # a corrupt or outdated file is rebuilt below
    model = identify_sbm(params, lmpc_options, demand_mol_s, operating_point)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(model.to_dict(), indent=1))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache location only costs a re-identification next time
    return model


# ----- scheduling -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SbmOptions:
    """Scheduler configuration; every default with its reason.

    replan_every: 4 intervals (hourly re-planning on a shrinking horizon from the measured tank).
    ramp_mol_s: 3 mol/s per interval, the largest setpoint move: the LMPC's first-interval error grows with
    the square of the move (0.03 mol/s at 3 mol/s, 0.8 mol/s at 12); the whole range is still crossed in 1 h.
    terminal_weight: 0.1 currency per mol of terminal tank deviation; far above the marginal value of stored
    product (≈36 kJ/mol · price ≈ 0.004 currency/mol at 400 /MWh), so the soft terminal constraint is exact.
    move_weight: 1e-4 currency per (mol/s)² of setpoint move: breaks ties in flat price stretches without
    moving the economic optimum.
    terminal_sump_steps, terminal_sump_tol_mol: the column sump is an integrator the LMPC moves with the
    setpoint (below ≈16.8 mol/s the economic targets need a lower holdup, down to ≈11 700 mol), so a day that
    ends at low production ends with its sump spent. The last ``terminal_sump_steps`` setpoints (default 8:
    the sump refills from its lowest target in ≈2 h) are kept where the economic sump is within
    ``terminal_sump_tol_mol`` (default 250 mol, 2.5 % of the sump band) of the day-start holdup; 0 turns the
    condition off. Applies where the LMPC tracks economic targets (at the nominal operating point the sump
    target is constant).
    ipopt_tol, ipopt_max_iter: Ipopt tolerance and iteration limit.
    cache_dir: where the identified SBM is stored ("" = $ASU_BENCH_CACHE, else cache/ beside the result store,
    else results/cache).
    lmpc: options of the tracking LMPC (a mapping of LmpcOptions fields).
    """

    replan_every: int = 4
    ramp_mol_s: float = 3.0
    terminal_weight: float = 0.1
    move_weight: float = 1e-4
    terminal_sump_steps: int = 8
    terminal_sump_tol_mol: float = 250.0
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 1000
    cache_dir: str = ""
    lmpc: LmpcOptions = field(default_factory=LmpcOptions)

    def __post_init__(self) -> None:
        if not (isinstance(self.replan_every, int) and self.replan_every >= 1):
            raise ValueError(f"SBM replan_every must be an integer >= 1, got {self.replan_every!r}")
        if not self.ramp_mol_s > 0:
            raise ValueError(f"SBM ramp_mol_s must be > 0, got {self.ramp_mol_s!r}")
        if not (self.terminal_weight > 0 and self.move_weight >= 0):
            raise ValueError("SBM terminal_weight must be > 0 and move_weight >= 0")
        if not (isinstance(self.terminal_sump_steps, int) and 0 <= self.terminal_sump_steps <= STEPS_PER_DAY):
            raise ValueError(f"SBM terminal_sump_steps must be an integer in [0, {STEPS_PER_DAY}], "
                             f"got {self.terminal_sump_steps!r}")
        if not self.terminal_sump_tol_mol > 0:
            raise ValueError(f"SBM terminal_sump_tol_mol must be > 0, got {self.terminal_sump_tol_mol!r}")
        if not (self.ipopt_tol > 0 and self.ipopt_max_iter >= 1):
            raise ValueError("SBM ipopt_tol must be > 0 and ipopt_max_iter >= 1")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> SbmOptions:
        """Build from an options dict; the ``lmpc`` sub-mapping becomes LmpcOptions (checked as such) first."""
        values = dict(options or {})
        lmpc = values.get("lmpc", {})
        values["lmpc"] = lmpc if isinstance(lmpc, LmpcOptions) else LmpcOptions.from_mapping(lmpc)
        return options_from_mapping(cls, values, "SBM")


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


# ----- the controller ---------------------------------------------------------------------------------------
class SbmController:
    """SBM scheduler + LMPC (registered name "sbm"); options are SbmOptions fields, ``lmpc`` a sub-mapping.

    The price the scheduler sees is the observation's forecast for the remaining intervals of the day. Every
    interval the current setpoint of the latest plan goes to the LMPC (held over its horizon, as in the
    identification). A failed plan is counted (solver_failed on that interval) and the previous plan, or the
    demand if there is none, stays in force.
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
        if self._lmpc is None or self.model is None:
            raise RuntimeError("SbmController.act called before reset")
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
            plan = plan_schedule(self.model, observation.forecast[:remaining], tank, p_hist, s_hist,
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
