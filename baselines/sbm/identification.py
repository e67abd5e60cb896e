"""Identification of the SBM from closed-loop step tests of the LMPC on the plant.

The production setpoint is stepped across its range (the real plant stepped by the shared Stepper, controlled
by ``baselines.lmpc.Lmpc``); least squares give a first- or second-order linear model of the achieved production
versus its setpoint, and polynomial static maps of net power, impurity and dT_IRC versus production (power with
a hinge at the demand, where the liquefier starts).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from baselines.lmpc import Lmpc, LmpcOptions, product_range
from baselines.sbm.model import SbmModel, hinge
from benchmark.plant import PlantParameters, Stepper
from benchmark.units import CONTROL_INTERVAL_S

# Static maps are fitted on intervals this many or more intervals after a setpoint change (quasi steady).
SETTLED_AFTER = 2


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
    width = params.liquefaction_smoothing_mol_s
    power_basis = np.column_stack([np.ones_like(p), p, p**2, hinge(p, demand_mol_s, width)])
    power, r2_power, rms_power = _fit_map(power_basis, data["p_net_w"][settled])
    cubic = np.column_stack([p**i for i in range(4)])
    log_imp, _, _ = _fit_map(cubic, np.log(data["impurity_ppm"][settled]))
    imp_resid = np.exp(cubic @ log_imp) - data["impurity_ppm"][settled]
    r2_imp = 1.0 - float(np.var(imp_resid) / np.var(data["impurity_ppm"][settled]))
    quad = cubic[:, :3]
    dt, r2_dt, rms_dt = _fit_map(quad, data["dt_irc_k"][settled])
    model = SbmModel(
        demand_mol_s=float(demand_mol_s), production_range=(lo, hi), a=a, b=b, c=c,
        power=tuple(power[:3]), power_hinge=float(power[3]), hinge_width_mol_s=float(width),
        log_impurity=tuple(log_imp), dt_irc=tuple(dt),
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
