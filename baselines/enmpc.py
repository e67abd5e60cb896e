"""Economic NMPC on the full plant DAE: the perfect-information bound of the suite.

The plant's own CasADi functions (``plant_functions(params).dae`` / ``.outputs`` / ``.quadrature``) are discretised
by Radau collocation on the quarter-hour control grid (piecewise-constant inputs, one or more finite elements per
interval) and the economic NLP is solved by Ipopt (MUMPS, exact Hessian). In closed loop the horizon shrinks to
the end of the day and the problem is re-solved every ``resolve_every`` intervals, warm-started from the previous
solution shifted; between solves the stored plan is applied.

NLP layout. The decision vector is one block per control interval, ``[u (4), X (m·n_x), Z (m·n_z)]`` with
m = degree · elements collocation points, followed by the global variables (the terminal slack when the terminal
constraint is soft). The constraints are one block per interval, ``[collocation (m·(n_x + n_z)), path outputs
(m·n_out)]``, followed by the global ones. Shifting a solution by k intervals is therefore slicing off k blocks.
All variables are scaled by the nominal steady state (inputs to [0, 1] of their range), the ODE residuals by the
same state scale, the path outputs by their bound magnitude.

Path constraints (``benchmark.constraints.PATH_CONSTRAINTS``) are imposed at every collocation point; Radau's last
point of every element is its end, so every interval end is included. Bounds on plain states (tank, sump) are
variable bounds, the others (impurity, ΔT_IRC) nonlinear constraints.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.plant import (
    CONTROL_INTERVAL_S,
    INPUT_NAMES,
    OUTPUT_NAMES,
    QUADRATURE_NAMES,
    PlantParameters,
    plant_functions,
    steady_state,
)

STEPS_PER_DAY = 96
J_PER_MWH = 3.6e9
# Ipopt statuses whose point is accepted as a plan (the second is a converged point at the acceptable tolerance).
ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# Plain states whose path bounds become variable bounds: output name -> layout attribute.
_STATE_OUTPUTS = {"n_tank_mol": "tank", "sump_holdup_mol": "sump"}


@dataclass(frozen=True)
class EnmpcOptions:
    """Options of the eNMPC; every default is stated with why."""

    # Last interval (exclusive, counted from the start of the day) the shrinking horizon plans to; None = end of
    # day (96). A shorter value makes a short "day" for tests: the terminal constraint then applies there.
    horizon: int | None = None
    # Re-solve hourly: prices are hourly-constant in the day-ahead data, and a re-solve costs seconds.
    resolve_every: int = 4
    # Radau degree 3 (order 5) on one element per 900-s interval reproduces the plant's interval energy to
    # well under 0.1 % (tested); the fast tray modes (≈1 s) are damped by Radau's stiff accuracy.
    degree: int = 3
    elements_per_interval: int = 1
    # Ipopt tolerance on the scaled problem; 1e-6 is Ipopt's own choice between accuracy and iterations.
    tol: float = 1e-6
    max_iter: int = 500
    # Terminal tank constraint: "hard" (equality, the seed's formulation) or "soft" (exact L1 penalty).
    terminal: str = "hard"
    # Soft-terminal weight [currency per mol off target]: ≈100× the largest marginal value of stored product
    # (≈36 kJ/mol at ≈1000 currency/MWh ≈ 0.01 currency/mol), so the penalty is exact when the target is reachable.
    terminal_weight: float = 1.0
    # Input-move regularisation [currency per squared move in units of the input range]: breaks ties on days when
    # prices hardly differ (calm or near-zero prices) without moving the economics (≪ 0.01 % of a day's cost).
    move_weight: float = 0.01
    # The NLP objective is objective_scale · Σ (price_k / mean|price|) · E_k [MWh] + regularisation: normalising by
    # the mean price makes Ipopt's path independent of the price level; 1000 per MWh puts the gradient in the
    # scaled inputs at O(10), where Ipopt needed fewest iterations (measured: see the module's tests/benchmarks).
    objective_scale: float = 1000.0
    # Build the NLP as one SX graph (expand=True): cheaper function evaluations than the MX call graph.
    expand: bool = True
    # Warm-start Ipopt's multipliers from the shifted previous solution as well as its primal point.
    warm_start_duals: bool = True
    # Extra Ipopt options passed through unchanged (e.g. {"print_level": 5, "print_timing_statistics": "yes"}).
    ipopt_options: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.horizon is not None and not 1 <= self.horizon <= STEPS_PER_DAY:
            raise ValueError(f"horizon must be in 1..{STEPS_PER_DAY} intervals or None, got {self.horizon}")
        for name in ("resolve_every", "degree", "elements_per_interval", "max_iter"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.degree > 9:
            raise ValueError(f"degree must be at most 9 (Radau collocation), got {self.degree}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")
        if self.terminal not in ("hard", "soft"):
            raise ValueError(f"terminal must be 'hard' or 'soft', got {self.terminal!r}")
        if not self.objective_scale > 0:
            raise ValueError(f"objective_scale must be positive, got {self.objective_scale}")
        if self.terminal_weight < 0 or self.move_weight < 0:
            raise ValueError("terminal_weight and move_weight must be non-negative")

    @property
    def day_end(self) -> int:
        return STEPS_PER_DAY if self.horizon is None else self.horizon

    @property
    def points(self) -> int:
        """Collocation points per control interval."""
        return self.degree * self.elements_per_interval

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any]) -> EnmpcOptions:
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(valid))
        if unknown:
            raise ValueError(f"unknown eNMPC option(s) {unknown}; valid options: {', '.join(valid)}")
        kwargs = dict(options)
        if "ipopt_options" in kwargs:
            passthrough = kwargs["ipopt_options"]
            if isinstance(passthrough, Mapping):
                passthrough = passthrough.items()
            kwargs["ipopt_options"] = tuple(sorted((str(k), v) for k, v in passthrough))
        for name in ("resolve_every", "degree", "elements_per_interval", "max_iter"):
            if name in kwargs:
                kwargs[name] = int(kwargs[name])
        if kwargs.get("horizon") is not None:
            kwargs["horizon"] = int(kwargs["horizon"])
        return cls(**kwargs)


@dataclass(frozen=True)
class WarmStart:
    """Primal (and optionally dual) point of the scaled NLP."""

    w: np.ndarray
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None


@dataclass(frozen=True)
class EnmpcSolution:
    """One open-loop solve. Arrays are per control interval; states include the initial state (n + 1 rows)."""

    inputs: np.ndarray  # (n, 4), ordered as INPUT_NAMES
    states: np.ndarray  # (n + 1, n_x) at the interval boundaries
    algebraics: np.ndarray  # (n, n_z) at the interval ends
    outputs: np.ndarray  # (n, len(OUTPUT_NAMES)) at the interval ends
    energies_j: np.ndarray  # (n, 4) e_comp, e_liq, e_tur, e_net over each interval (collocation quadrature)
    prices: np.ndarray  # (n,)
    predicted_cost: float  # Σ price · E_net [currency], without regularisation or penalty
    objective: float  # the NLP objective [currency]
    status: str
    iterations: int
    solve_time_s: float
    success: bool
    warm_start: WarmStart = field(repr=False)

    @property
    def n_intervals(self) -> int:
        return len(self.inputs)

    def output(self, name: str) -> np.ndarray:
        return self.outputs[:, OUTPUT_NAMES.index(name)]

    def shifted(self, k: int, with_duals: bool = True) -> WarmStart:
        """Warm start for the problem k intervals later: drop the first k interval blocks."""
        return _shift(self.warm_start, k, self.n_intervals, with_duals)


def _collocation(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radau IIA collocation: C[r, j] = dℓ_r/dτ at τ_j (r over τ0 = 0 and the d points), D[r] = ℓ_r(1), B[j]."""
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    c = np.zeros((degree + 1, degree + 1))
    d = np.zeros(degree + 1)
    b = np.zeros(degree + 1)
    for r in range(degree + 1):
        poly = np.poly1d([1.0])
        for s in range(degree + 1):
            if s != r:
                poly *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        d[r] = poly(1.0)
        dpoly = np.polyder(poly)
        c[r] = [dpoly(t) for t in tau]
        b[r] = np.polyint(poly)(1.0)
    return c[:, 1:], d, b[1:]


@cache
def _scales(params: PlantParameters) -> tuple[np.ndarray, np.ndarray]:
    """Variable scales from the nominal steady state (holdups in their own magnitude, tank ≈ 1e6 mol)."""
    state, _ = steady_state(params)
    return np.maximum(np.abs(state.x), 1e-3), np.maximum(np.abs(state.z), 1e-3)


def _path_rows() -> tuple[list[tuple[int, float, float, float]], list[tuple[str, float, float]]]:
    """Split the constraint table into (output index, lower, upper, scale) rows and plain-state bounds."""
    rows, states = [], []
    for c in PATH_CONSTRAINTS:
        if c.output in _STATE_OUTPUTS:
            states.append((_STATE_OUTPUTS[c.output], c.lower, c.upper))
        else:
            scale = max(abs(c.lower), abs(c.upper), 1.0)
            rows.append((OUTPUT_NAMES.index(c.output), c.lower, c.upper, scale))
    return rows, states


class EnmpcProblem:
    """The economic NLP over ``n_intervals`` control intervals, built once and solved for any (x0, prices).

    ``solve(x0, z0, prices, u_prev=None, warm_start=None)``: x0 is the differential state at the start, z0 the
    algebraic state (initial guess only), u_prev the inputs applied before (reference of the first move penalty).
    """

    def __init__(self, params: PlantParameters, options: EnmpcOptions, n_intervals: int,
                 dt_s: float = CONTROL_INTERVAL_S) -> None:
        if n_intervals < 1:
            raise ValueError(f"n_intervals must be at least 1, got {n_intervals}")
        self.params, self.options, self.n = params, options, int(n_intervals)
        self.dt_s = float(dt_s)
        fn = plant_functions(params)
        self.layout = lay = fn.layout
        self.nx, self.nz, self.nu, self.m = lay.n_x, lay.n_z, len(INPUT_NAMES), options.points
        self.block = self.nu + self.m * (self.nx + self.nz)
        self.x_scale, self.z_scale = _scales(params)
        self.u_lo, self.u_hi = params.bounds.as_arrays()
        self.path_rows, self.state_bounds = _path_rows()
        self.n_global = 1 if options.terminal == "soft" else 0
        started = time.perf_counter()
        self._interval = self._interval_function(fn)
        self._solver, self._bounds = self._build()
        self.build_time_s = time.perf_counter() - started

    # ----------------------------------------------------------------------------------------- construction

    def _interval_function(self, fn) -> ca.Function:
        """One control interval in scaled variables: (x_start, block, demand) -> (residuals, x_end, energies)."""
        o, nx, nz, nu = self.options, self.nx, self.nz, self.nu
        c, d_end, b = _collocation(o.degree)
        h = self.dt_s / o.elements_per_interval
        xs_s = ca.SX.sym("x_start", nx)
        blk = ca.SX.sym("block", self.block)
        dem = ca.SX.sym("demand")
        xsc, zsc = ca.DM(self.x_scale), ca.DM(self.z_scale)
        u = ca.DM(self.u_lo) + ca.DM(self.u_hi - self.u_lo) * blk[:nu]
        xs_all = ca.reshape(blk[nu : nu + self.m * nx], nx, self.m)
        zs_all = ca.reshape(blk[nu + self.m * nx :], nz, self.m)
        q_idx = [QUADRATURE_NAMES.index(n) for n in ("e_comp_j", "e_liq_j", "e_tur_j", "e_net_j")]
        coll, paths, energy = [], [], ca.SX.zeros(4)
        x_prev = xs_s
        for e in range(o.elements_per_interval):
            pts = [x_prev] + [xs_all[:, e * o.degree + j] for j in range(o.degree)]
            for j in range(o.degree):
                col = e * o.degree + j
                x_j = xsc * xs_all[:, col]
                z_j = zsc * zs_all[:, col]
                ode, alg = fn.dae(x_j, z_j, u, dem)
                slope = sum(c[r, j] * pts[r] for r in range(o.degree + 1))
                coll += [slope - h * ode / xsc, alg]
                y = fn.outputs(x_j, z_j, u, dem)
                paths += [y[i] / scale for i, _, _, scale in self.path_rows]
                q = fn.quadrature(x_j, z_j, u, dem)
                energy += h * b[j] * ca.vertcat(*[q[i] for i in q_idx])
            # Radau: the last collocation point is the element end (d_end = e_d), kept for clarity.
            x_prev = sum(d_end[r] * pts[r] for r in range(o.degree + 1))
        residual = ca.vertcat(*coll, *paths)
        return ca.Function("enmpc_interval", [xs_s, blk, dem], [residual, x_prev, energy],
                           ["x_start", "block", "demand"], ["residual", "x_end", "energy"])

    def _build(self):
        o, n, nu = self.options, self.n, self.nu
        nw = n * self.block + self.n_global
        w = ca.MX.sym("w", nw)
        # Parameters: scaled x0, prices, previous inputs (scaled to [0, 1]), demand, terminal target.
        x0 = ca.MX.sym("x0", self.nx)
        prices = ca.MX.sym("prices", n)
        u_prev = ca.MX.sym("u_prev", nu)
        demand = ca.MX.sym("demand")
        target = ca.MX.sym("target")
        weight = ca.MX.sym("weight")  # objective_scale / mean|price| [1/currency]
        blocks = ca.reshape(w[: n * self.block], self.block, n)
        mapped = self._interval.map(n)
        # x_start of interval k is x_end of interval k - 1: Radau's end point is the last collocation state.
        x_ends = blocks[nu + (self.m - 1) * self.nx : nu + self.m * self.nx, :]
        starts = ca.horzcat(x0, x_ends[:, : n - 1]) if n > 1 else x0
        residual, _, energy = mapped(starts, blocks, ca.repmat(demand, 1, n))
        g = [ca.vec(residual)]
        cost = ca.dot(prices, energy[3, :].T) / J_PER_MWH
        us = ca.horzcat(u_prev, blocks[:nu, :])
        moves = us[:, 1:] - us[:, :-1]
        objective = cost + o.move_weight * ca.sumsqr(moves)
        tank_end = x_ends[self.layout.tank, n - 1] * self.x_scale[self.layout.tank]
        if o.terminal == "soft":
            slack = w[-1] * 1e3  # mol, scaled by 1e3 so the slack variable is O(1)-O(100)
            objective += o.terminal_weight * slack
            g += [(tank_end - target + slack) / 1e3, (target + slack - tank_end) / 1e3]
        p = ca.vertcat(x0, prices, u_prev, demand, target, weight)
        nlp = {"x": w, "p": p, "f": weight * objective, "g": ca.vertcat(*g)}
        opts = {
            "expand": o.expand,
            "postpone_expand": True,
            "print_time": False,
            "ipopt": {
                "tol": o.tol,
                "max_iter": o.max_iter,
                "print_level": 0,
                "sb": "yes",
                "linear_solver": "mumps",
                "hessian_approximation": "exact",
                # The cold start is a steady state, feasible: a small initial barrier keeps Ipopt from first
                # pushing every input to the middle of its box (measured: 51 vs 162 iterations for a full day).
                "mu_init": 1e-3,
                **dict(o.ipopt_options),
            },
        }
        solver = ca.nlpsol("enmpc", "ipopt", nlp, opts)
        self._cost_fn = ca.Function("enmpc_cost", [w, p], [cost, ca.reshape(energy, 4, n)])
        return solver, self._static_bounds()

    def _static_bounds(self):
        o, n = self.options, self.n
        lbx_blk = np.full(self.block, -np.inf)
        ubx_blk = np.full(self.block, np.inf)
        lbx_blk[: self.nu], ubx_blk[: self.nu] = 0.0, 1.0
        for attr, lo, hi in self.state_bounds:
            idx = getattr(self.layout, attr)
            for j in range(self.m):
                lbx_blk[self.nu + j * self.nx + idx] = lo / self.x_scale[idx]
                ubx_blk[self.nu + j * self.nx + idx] = hi / self.x_scale[idx]
        # Holdups and temperatures stay positive; the bound keeps Ipopt out of log/power domain errors.
        lbx_blk[self.nu :] = np.maximum(lbx_blk[self.nu :], 0.0)
        lbx = np.tile(lbx_blk, n)
        ubx = np.tile(ubx_blk, n)
        if self.n_global:
            lbx, ubx = np.append(lbx, 0.0), np.append(ubx, np.inf)
        n_coll = self.m * (self.nx + self.nz)
        lbg_blk = np.concatenate([np.zeros(n_coll), np.tile([lo / s for _, lo, _, s in self.path_rows], self.m)])
        ubg_blk = np.concatenate([np.zeros(n_coll), np.tile([hi / s for _, _, hi, s in self.path_rows], self.m)])
        lbg, ubg = np.tile(lbg_blk, n), np.tile(ubg_blk, n)
        if self.n_global:
            lbg, ubg = np.append(lbg, [0.0, 0.0]), np.append(ubg, [np.inf, np.inf])
        return lbx, ubx, lbg, ubg

    @property
    def tank_end_index(self) -> int:
        """Index in w of the tank state at the end of the horizon."""
        return (self.n - 1) * self.block + self.nu + (self.m - 1) * self.nx + self.layout.tank

    # ------------------------------------------------------------------------------------------------ solve

    def initial_guess(self, x0: np.ndarray, z0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Constant trajectory at (x0, z0, u0): the steady state when x0 is one."""
        u_s = (np.clip(u0, self.u_lo, self.u_hi) - self.u_lo) / (self.u_hi - self.u_lo)
        blk = np.concatenate([u_s, np.tile(x0 / self.x_scale, self.m), np.tile(z0 / self.z_scale, self.m)])
        w = np.tile(blk, self.n)
        return np.append(w, np.zeros(self.n_global))

    def solve(self, x0, z0, prices, u_prev=None, warm_start: WarmStart | None = None,
              demand_mol_s: float | None = None, target_tank_mol: float = TERMINAL_TANK_MOL) -> EnmpcSolution:
        x0 = np.asarray(x0, dtype=float).ravel()
        z0 = np.asarray(z0, dtype=float).ravel()
        prices = np.asarray(prices, dtype=float).ravel()
        if x0.shape != (self.nx,) or z0.shape != (self.nz,):
            raise ValueError(f"x0 and z0 must have {self.nx} and {self.nz} entries, got {x0.size} and {z0.size}")
        if prices.shape != (self.n,) or not np.all(np.isfinite(prices)):
            raise ValueError(f"prices must be {self.n} finite values for this horizon, got {prices.size}")
        demand = self.params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
        u_prev = np.asarray(self.u_lo + self.u_hi, dtype=float) / 2 if u_prev is None else np.asarray(u_prev, float)
        u_prev_s = (u_prev - self.u_lo) / (self.u_hi - self.u_lo)
        weight = self.options.objective_scale / max(float(np.mean(np.abs(prices))), 1.0)
        p = np.concatenate([x0 / self.x_scale, prices, u_prev_s, [demand, target_tank_mol, weight]])
        lbx, ubx, lbg, ubg = self._bounds
        if self.options.terminal == "hard":
            lbx, ubx = lbx.copy(), ubx.copy()
            k = self.tank_end_index
            lbx[k] = ubx[k] = target_tank_mol / self.x_scale[self.layout.tank]
        args = {"p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if warm_start is None:
            args["x0"] = self.initial_guess(x0, z0, u_prev)
        else:
            args["x0"] = warm_start.w
            if warm_start.lam_x is not None and warm_start.lam_g is not None:
                args["lam_x0"], args["lam_g0"] = warm_start.lam_x, warm_start.lam_g
        solver = self._solver
        if warm_start is not None and warm_start.lam_x is not None:
            solver = self._warm_solver()
        started = time.perf_counter()
        res = solver(**args)
        elapsed = time.perf_counter() - started
        stats = solver.stats()
        return self._solution(res, stats, elapsed, x0, prices, demand, p, weight)

    def _warm_solver(self):
        if not hasattr(self, "_warm"):
            # Same NLP and derivative functions; only Ipopt's initialisation differs.
            opts = {
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-9,
                "warm_start_mult_bound_push": 1e-9,
                "warm_start_slack_bound_push": 1e-9,
                "mu_init": 1e-5,
            }
            self._warm = self._rebuild_with(opts)
        return self._warm

    def _rebuild_with(self, extra: dict[str, Any]):
        o = self.options
        merged = {**dict(o.ipopt_options), **extra}
        clone = EnmpcProblem.__new__(EnmpcProblem)
        clone.__dict__.update(self.__dict__)
        clone.options = _replace_ipopt(o, merged)
        solver, _ = clone._build()
        return solver

    def _solution(self, res, stats, elapsed, x0, prices, demand, p, weight) -> EnmpcSolution:
        n, nu, nx, nz, m = self.n, self.nu, self.nx, self.nz, self.m
        w = np.asarray(res["x"]).ravel()
        blocks = w[: n * self.block].reshape(n, self.block)
        inputs = np.clip(self.u_lo + (self.u_hi - self.u_lo) * blocks[:, :nu], self.u_lo, self.u_hi)
        x_end = blocks[:, nu + (m - 1) * nx : nu + m * nx] * self.x_scale
        z_end = blocks[:, nu + m * nx + (m - 1) * nz : nu + m * (nx + nz)] * self.z_scale
        states = np.vstack([x0, x_end])
        fn = plant_functions(self.params)
        outputs = np.array([np.asarray(fn.outputs(x_end[k], z_end[k], inputs[k], demand)).ravel()
                            for k in range(n)])
        cost, energy = self._cost_fn(w, p)
        status = str(stats.get("return_status", "unknown"))
        return EnmpcSolution(
            inputs=inputs,
            states=states,
            algebraics=z_end,
            outputs=outputs,
            energies_j=np.asarray(energy).T,
            prices=prices,
            predicted_cost=float(cost),
            objective=float(res["f"]) / weight,
            status=status,
            iterations=int(stats.get("iter_count", -1)),
            solve_time_s=elapsed,
            success=bool(stats.get("success", False)) and status in ACCEPTED_STATUSES,
            warm_start=WarmStart(w=w, lam_x=np.asarray(res["lam_x"]).ravel(),
                                 lam_g=np.asarray(res["lam_g"]).ravel()),
        )


def _replace_ipopt(options: EnmpcOptions, merged: Mapping[str, Any]) -> EnmpcOptions:
    from dataclasses import replace

    return replace(options, ipopt_options=tuple(sorted(merged.items())))


def _shift(ws: WarmStart, k: int, n: int, with_duals: bool) -> WarmStart:
    """Drop the first k of n interval blocks of a primal-dual point (blocks are equal-sized, globals trail)."""
    if not 0 <= k < n:
        raise ValueError(f"cannot shift a {n}-interval solution by {k} intervals")

    def cut(v: np.ndarray | None, per_block_total: int | None = None) -> np.ndarray | None:
        if v is None:
            return None
        block = per_block_total
        return v[k * block :]

    nw_block = _block_size(ws.w, n)
    w = cut(ws.w, nw_block)
    if not with_duals or ws.lam_x is None or ws.lam_g is None:
        return WarmStart(w=w)
    ng_block = _block_size(ws.lam_g, n)
    return WarmStart(w=w, lam_x=cut(ws.lam_x, nw_block), lam_g=cut(ws.lam_g, ng_block))


def _block_size(v: np.ndarray, n: int) -> int:
    # Globals (≤ 2 entries) trail the n equal blocks.
    for trailing in (0, 1, 2):
        if (v.size - trailing) % n == 0:
            return (v.size - trailing) // n
    raise ValueError(f"vector of size {v.size} does not split into {n} interval blocks")


@cache
def enmpc_problem(params: PlantParameters, options: EnmpcOptions, n_intervals: int) -> EnmpcProblem:
    """Cached problem per (params, options, n): the shrinking horizon reuses each size across days."""
    return EnmpcProblem(params, options, n_intervals)
