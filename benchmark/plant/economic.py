"""The economic operating point: the cheapest steady state at a given production, and the target calculator.

A demand-response saving is only price response if it is measured against the cheapest way to run the plant at
constant production. ``economic_steady_state`` finds that point from the plant's own equations: minimum net
power over every steady lever (air flow, turbine split, reflux fraction and the sump holdup, whose level sets the
IRC's wetted area) subject to the path constraints with a small back-off and the input box. The sump holdup is a
decision because it is an integrator every controller can move: a reference that left it at its nominal level
would let a controller "save" by filling the sump during the day.

The ``TargetCalculator`` maps any production setpoint in the feasible range to its economic inputs and outputs
(the same problem at that production); points are solved on first use and cached.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from benchmark.constraints import path_constraint
from benchmark.plant.model import OUTPUT_NAMES, plant_functions
from benchmark.plant.parameters import PlantParameters
from benchmark.plant.simulator import PlantError, PlantState, evaluate_outputs, steady_state

# Back-offs from the path bounds at steady state: a reference that sat exactly on a bound would be violated by
# the first disturbance or round-off of any controller that tracks it.
IMPURITY_MARGIN_PPM = 15.0  # 1 % of the 1500 ppm bound
DT_IRC_MARGIN_K = 0.05  # 1.7 % of the 3 K band
SUMP_MARGIN_FRACTION = 0.05  # of the sump band: 500 mol inside 5 000-15 000 mol
# What an end-of-day deviation of the column sump's holdup is worth tomorrow [J/mol], for the default plant
# (docs/plant.md §5d, recomputed by tests/test_enmpc.py): the extra energy of a day at a flat price that starts
# 2 000 mol below the economic holdup and returns to it (a shortfall made up), and the energy saved by a day
# that starts 480 mol above it (the band's upper bound less the holdup) and returns (a surplus drawn down), both
# per mol and against a day that starts on it, eNMPC-optimal. The sump refills through the drain, so its
# inventory is cheap next to the tank's; the holding cost is quadratic in the deviation, and the rate at
# 2 000 mol, the size controllers leave, is what a linear valuation can state.
SUMP_SHORTFALL_J_PER_MOL = 2_184.0
SUMP_SURPLUS_J_PER_MOL = 614.0
# Feasibility of a steady state's residuals (mol/s and bar-scale algebraics), as for the Newton steady state.
RESIDUAL_TOLERANCE = 1e-6


@dataclass(frozen=True)
class EconomicPoint:
    """A steady state with its inputs (drain balancing the sump) and outputs."""

    state: PlantState
    inputs: np.ndarray
    outputs: dict[str, float]
    production_mol_s: float
    sump_holdup_mol: float

    @property
    def p_net_w(self) -> float:
        return self.outputs["p_net_w"]


def _sump_bounds() -> tuple[float, float]:
    c = path_constraint("sump")
    margin = SUMP_MARGIN_FRACTION * (c.upper - c.lower)
    return c.lower + margin, c.upper - margin


@cache
def _economic_nlp(params: PlantParameters) -> tuple[ca.Function, dict[str, np.ndarray]]:
    """min P_net s.t. steady state (tank excluded), production = target, path constraints with back-off.

    Parameters of the NLP: [production target, demand, tank level].
    """
    fn = plant_functions(params)
    lay = fn.layout
    x = ca.MX.sym("x", lay.n_x)
    z = ca.MX.sym("z", lay.n_z)
    u = ca.MX.sym("u", 4)
    par = ca.MX.sym("par", 3)
    production, demand, tank = par[0], par[1], par[2]
    x_full = ca.vertcat(x[: lay.tank], tank, x[lay.tank + 1 :])
    ode, alg = fn.dae(x_full, z, u, demand)
    y = fn.outputs(x_full, z, u, demand)
    out = {name: y[OUTPUT_NAMES.index(name)] for name in ("impurity_ppm", "dt_irc_k", "product_mol_s", "p_net_w")}
    steady = ca.vertcat(ode[: lay.tank], ode[lay.tank + 1 :], alg)
    pins = [x[lay.tank] - tank, out["product_mol_s"] - production]
    g = ca.vertcat(steady, *pins, out["impurity_ppm"], out["dt_irc_k"])
    n_eq = steady.shape[0] + len(pins)
    imp, dt = path_constraint("impurity"), path_constraint("dt_irc")
    lbg = np.concatenate([np.zeros(n_eq), [imp.lower, dt.lower + DT_IRC_MARGIN_K]])
    ubg = np.concatenate([np.zeros(n_eq), [imp.upper - IMPURITY_MARGIN_PPM, dt.upper - DT_IRC_MARGIN_K]])
    w = ca.vertcat(x, z, u)
    # Scaled objective (kW) so Ipopt's tolerances mean something.
    nlp = {"x": w, "p": par, "f": out["p_net_w"] * 1e-3, "g": g}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.acceptable_tol": 1e-8,
            "ipopt.max_iter": 500, "ipopt.sb": "yes", "ipopt.constr_viol_tol": 1e-10}
    solver = ca.nlpsol("economic_steady_state", "ipopt", nlp, opts)
    lower_u, upper_u = params.bounds.as_arrays()
    lbx = np.concatenate([np.zeros(lay.n_x), np.full(lay.n_z, -np.inf), lower_u])
    ubx = np.concatenate([np.full(lay.n_x, np.inf), np.full(lay.n_z, np.inf), upper_u])
    lo, hi = _sump_bounds()
    lbx[lay.sump], ubx[lay.sump] = lo, hi
    return solver, {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}


def _solve(params: PlantParameters, production_mol_s: float, demand_mol_s: float, tank_mol: float,
           start: tuple[PlantState, np.ndarray]) -> EconomicPoint:
    solver, bounds = _economic_nlp(params)
    lay = plant_functions(params).layout
    state0, u0 = start
    w0 = np.concatenate([state0.x, state0.z, u0])
    par = [production_mol_s, demand_mol_s, tank_mol]
    res = solver(x0=w0, p=par, **bounds)
    stats = solver.stats()
    w = np.asarray(res["x"]).ravel()
    x, z, u = w[: lay.n_x].copy(), w[lay.n_x : lay.n_x + lay.n_z], w[lay.n_x + lay.n_z :]
    x[lay.tank] = tank_mol
    state = PlantState(x=x, z=z)
    residual = _steady_residual(params, state, u, demand_mol_s)
    if not stats["success"] or residual > RESIDUAL_TOLERANCE:
        raise PlantError(
            f"economic steady state at production {production_mol_s:g} mol/s not found: Ipopt "
            f"{stats['return_status']}, max steady-state residual {residual:.3g}"
        )
    outputs = evaluate_outputs(params, state, u, demand_mol_s)
    return EconomicPoint(state=state, inputs=np.clip(u, *params.bounds.as_arrays()), outputs=outputs,
                         production_mol_s=float(outputs["product_mol_s"]), sump_holdup_mol=float(x[lay.sump]))


def _steady_residual(params: PlantParameters, state: PlantState, inputs: np.ndarray, demand_mol_s: float) -> float:
    fn = plant_functions(params)
    lay = fn.layout
    ode, alg = fn.dae(state.x, state.z, inputs, demand_mol_s)
    ode = np.asarray(ode).ravel()
    return float(np.abs(np.concatenate([np.delete(ode, lay.tank), np.asarray(alg).ravel()])).max())


@cache
def economic_steady_state(params: PlantParameters, production_mol_s: float | None = None,
                          demand_mol_s: float | None = None, tank_mol: float | None = None) -> EconomicPoint:
    """Cheapest steady state producing ``production_mol_s`` (default: the demand), sump holdup free.

    Minimises net power subject to the steady-state equations, the input box, impurity ≤ 1500 − 15 ppm,
    2.05 K ≤ ΔT_IRC ≤ 4.95 K and the sump holdup within its band less 5 % at each end. Raises PlantError if
    Ipopt does not converge to a steady state.
    """
    demand = params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
    production = demand if production_mol_s is None else float(production_mol_s)
    tank = params.tank_initial_mol if tank_mol is None else float(tank_mol)
    return _solve(params, production, demand, tank, steady_state(params, demand_mol_s=demand, tank_mol=tank))


class TargetCalculator:
    """Economic inputs and outputs for any production setpoint: the target an LMPC tracks.

    Each target is the economic steady state at that production (sump holdup free, as in the reference: at or
    above ≈16.8 mol/s it stays at the reference's full holdup; below, the ΔT_IRC floor needs a lower one).
    Exact points are solved on a grid of ``GRID_MOL_S`` on first use and cached; a setpoint between grid
    points gets the linear interpolation of its two neighbours (the steady-state map is smooth, and the LMPC
    tracks these targets softly, except the product, which is the setpoint itself).
    """

    GRID_MOL_S = 0.1

    def __init__(self, params: PlantParameters, demand_mol_s: float | None = None,
                 tank_mol: float | None = None) -> None:
        self.params = params
        self.demand_mol_s = params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
        self.tank_mol = params.tank_initial_mol if tank_mol is None else float(tank_mol)
        self.reference = economic_steady_state(params, None, self.demand_mol_s, self.tank_mol)
        self._infeasible: set[float] = set()

    def point(self, production_mol_s: float) -> EconomicPoint:
        """The exact economic steady state at this production (cached per process)."""
        return economic_steady_state(self.params, float(production_mol_s), self.demand_mol_s, self.tank_mol)

    def _bracket(self, production_mol_s: float) -> tuple[EconomicPoint, EconomicPoint, float]:
        if not np.isfinite(production_mol_s):
            raise ValueError(f"production setpoint must be finite, got {production_mol_s}")
        k = np.floor(production_mol_s / self.GRID_MOL_S)
        lo, hi = round(k * self.GRID_MOL_S, 9), round((k + 1) * self.GRID_MOL_S, 9)
        weight = (production_mol_s - lo) / (hi - lo)
        a, b = self._grid_point(lo), self._grid_point(hi)
        if a is None or b is None:  # a neighbour beyond the feasible range's end: the exact point itself
            exact = self.point(production_mol_s)
            return exact, exact, 0.0
        return a, b, float(weight)

    def _grid_point(self, production_mol_s: float) -> EconomicPoint | None:
        """The grid point, or None where no feasible steady state exists (remembered: Ipopt needs many
        iterations to prove infeasibility, and RL agents probe the range's ends every step)."""
        if production_mol_s not in self._infeasible:
            try:
                return self.point(production_mol_s)
            except PlantError:
                self._infeasible.add(production_mol_s)
        return None

    def inputs(self, production_mol_s: float) -> np.ndarray:
        a, b, w = self._bracket(production_mol_s)
        return (1.0 - w) * a.inputs + w * b.inputs

    def inputs_and_sump_holdup(self, production_mol_s: float) -> tuple[np.ndarray, float]:
        """The target's inputs and its sump holdup [mol], from one look-up (a plant step's map needs both)."""
        a, b, w = self._bracket(production_mol_s)
        return (1.0 - w) * a.inputs + w * b.inputs, (1.0 - w) * a.sump_holdup_mol + w * b.sump_holdup_mol

    def outputs(self, production_mol_s: float) -> dict[str, float]:
        a, b, w = self._bracket(production_mol_s)
        return {name: (1.0 - w) * a.outputs[name] + w * b.outputs[name] for name in a.outputs}

    def marginal_energies_j_per_mol(self, step_mol_s: float = 0.5) -> tuple[float, float]:
        """(below, above): d P_net / d production just below and just above demand at the reference [J/mol].

        Above demand the surplus is liquefied into the tank, so ``above`` includes the liquefier: what a mol of
        tank inventory costs to make; ``below`` is what not making a mol saves (nothing is liquefied). The step
        (0.5 mol/s) is far beyond the liquefaction switch's 0.02 mol/s smoothing.
        """
        ref = self.reference
        up, down = self.point(self.demand_mol_s + step_mol_s), self.point(self.demand_mol_s - step_mol_s)
        above = (up.p_net_w - ref.p_net_w) / (up.production_mol_s - ref.production_mol_s)
        below = (ref.p_net_w - down.p_net_w) / (ref.production_mol_s - down.production_mol_s)
        return below, above


@cache
def target_calculator(params: PlantParameters, demand_mol_s: float | None = None,
                      tank_mol: float | None = None) -> TargetCalculator:
    """One shared calculator per (parameters, demand, tank level) in a process."""
    return TargetCalculator(params, demand_mol_s, tank_mol)


def operating_point(params: PlantParameters, kind: str, demand_mol_s: float, tank_mol: float
                    ) -> tuple[PlantState, np.ndarray]:
    """(state, inputs) of the named operating point: "economic" (default of the suite) or "nominal" (the seed's)."""
    if kind == "economic":
        point = economic_steady_state(params, None, demand_mol_s, tank_mol)
        return point.state, point.inputs.copy()
    if kind == "nominal":
        return steady_state(params, demand_mol_s=demand_mol_s, tank_mol=tank_mol)
    raise ValueError(f"unknown operating point {kind!r}; valid: economic, nominal")
