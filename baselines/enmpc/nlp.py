"""The eNMPC's collocation NLP: Radau collocation of the plant DAE per control interval, the economic objective,
the terminal conditions, the structured derivatives and the static bounds (layout: see the package docstring)."""

from __future__ import annotations

import time
from functools import cache

import casadi as ca
import numpy as np

from baselines.enmpc.options import EnmpcOptions
from baselines.enmpc.solution import ENERGY_NAMES
from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.metrics import InventoryRates
from benchmark.plant import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    QUADRATURE_NAMES,
    PlantParameters,
    plant_functions,
    steady_state,
)
from benchmark.units import CONTROL_INTERVAL_S, J_PER_MWH

# Plain states whose path bounds become variable bounds: output name -> layout attribute.
_STATE_OUTPUTS = {"n_tank_mol": "tank", "sump_holdup_mol": "sump"}
_SLACK_SCALE_MOL = 1e3  # the valued terminal's slack variables are in 1000 mol
# A slack's upper bound [1000 mol], far beyond any holdup: a slack whose price is 0 (the concave case) stays finite.
_SLACK_MAX = 1e4
# Smoothing of |deviation| where the valuation is concave (a negative price) [1000 mol]: underestimates |d| by at
# most 10 mol, i.e. ≤ 10 mol · 10 kJ/mol · |price| / 3.6e9, 3e-4 currency at 10 currency/MWh.
_ABS_SMOOTHING = 1e-2
TERMINAL_STATES = ("tank", "sump")
# Per terminal state, the valuation's coefficients (currency per mol): mid, the positive and the negative part of half.
N_VALUATION = 3 * len(TERMINAL_STATES)


def _lagrange(nodes: np.ndarray, r: int) -> np.poly1d:
    poly = np.poly1d([1.0])
    for s, node in enumerate(nodes):
        if s != r:
            poly *= np.poly1d([1.0, -node]) / (nodes[r] - node)
    return poly


def radau_collocation(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radau IIA: C[r, j] = dℓ_r/dτ at τ_j for the state basis on τ0 = 0 and the d points, D[r] = ℓ_r(1), and the
    Radau quadrature weights B[j] = ∫ℓ̃_j of the basis on the d points alone (exact to degree 2d - 2)."""
    points = np.array(ca.collocation_points(degree, "radau"))
    tau = np.append(0.0, points)
    basis = [_lagrange(tau, r) for r in range(degree + 1)]
    c = np.array([[np.polyder(ell)(t) for t in points] for ell in basis])
    d = np.array([ell(1.0) for ell in basis])
    b = np.array([np.polyint(_lagrange(points, j))(1.0) for j in range(degree)])
    return c, d, b



def valuation_coefficients(rates: InventoryRates, price: float) -> np.ndarray:
    """The NLP's valuation parameters: per terminal state (TERMINAL_STATES) mid, max(half, 0), min(half, 0) with
    the charge of a deviation d = −mid · d + half · |d| [currency], mid = price · (e− + e+) / 2 / 3.6e9 and half =
    price · (e− − e+) / 2 / 3.6e9 (e+ the surplus, e− the shortfall rate): `benchmark.metrics.inventory_value`."""
    pairs = {"tank": (rates.tank_surplus_j_per_mol, rates.tank_shortfall_j_per_mol),
             "sump": (rates.sump_surplus_j_per_mol, rates.sump_shortfall_j_per_mol)}
    out = []
    for attr in TERMINAL_STATES:
        surplus, shortfall = pairs[attr]
        mid, half = price * (shortfall + surplus) / 2 / J_PER_MWH, price * (shortfall - surplus) / 2 / J_PER_MWH
        out += [mid, max(half, 0.0), min(half, 0.0)]
    return np.array(out)


@cache
def _scales(params: PlantParameters) -> tuple[np.ndarray, np.ndarray]:
    """Variable scales from the nominal steady state (each holdup in its own magnitude, the tank ≈ 1.7e6 mol)."""
    state, _ = steady_state(params)
    return np.maximum(np.abs(state.x), 1e-3), np.maximum(np.abs(state.z), 1e-3)


def _path_rows() -> tuple[list[tuple[int, float, float, float]], list[tuple[str, float, float]]]:
    """Split the constraint table into (output index, lower, upper, scale) rows and plain-state bounds."""
    rows, states = [], []
    for c in PATH_CONSTRAINTS:
        if c.output in _STATE_OUTPUTS:
            states.append((_STATE_OUTPUTS[c.output], c.lower, c.upper))
        else:
            rows.append((OUTPUT_NAMES.index(c.output), c.lower, c.upper, max(abs(c.lower), abs(c.upper), 1.0)))
    return rows, states


class CollocationNlp:
    """The NLP over ``n_intervals`` control intervals in scaled variables, built once; ``EnmpcProblem`` solves it."""

    def __init__(self, params: PlantParameters, options: EnmpcOptions, n_intervals: int,
                 dt_s: float = CONTROL_INTERVAL_S) -> None:
        if n_intervals < 1:
            raise ValueError(f"n_intervals must be at least 1, got {n_intervals}")
        self.params, self.options, self.n, self.dt_s = params, options, int(n_intervals), float(dt_s)
        fn = plant_functions(params)
        self.layout = fn.layout
        self.nx, self.nz, self.nu, self.m = fn.layout.n_x, fn.layout.n_z, len(INPUT_NAMES), options.points
        self.w_block = self.nu + self.m * (self.nx + self.nz)
        self.x_scale, self.z_scale = _scales(params)
        self.u_lo, self.u_hi = params.bounds.as_arrays()
        self.path_rows, self.state_bounds = _path_rows()
        # Terminal conditions in the order of their slacks: the tank always, the sump unless it is free.
        self.terminal_states = TERMINAL_STATES if options.terminal_sump == "start" else TERMINAL_STATES[:1]
        self.n_global = len(self.terminal_states) if options.terminal == "valued" else 0
        self._x_end_offset = self.nu + (self.m - 1) * self.nx  # Radau: the last point is the interval end
        self._build_started = time.perf_counter()
        self._interval = self._interval_function(fn)
        self.g_block = self._interval.size1_out(0)
        self._nlp, self._derivatives = self._formulate()
        self._bounds = self._static_bounds()

    @property
    def n_w(self) -> int:
        return self.n * self.w_block + self.n_global

    def end_index(self, attr: str) -> int:
        """Index in w of the state ``layout.<attr>`` at the end of the horizon."""
        return (self.n - 1) * self.w_block + self._x_end_offset + getattr(self.layout, attr)

    # ----------------------------------------------------------------------------------------- construction

    def _interval_function(self, fn) -> ca.Function:
        """One control interval in scaled variables: (x_start, block, demand) -> (residuals, x_end, energies)."""
        o, nx, nz, nu = self.options, self.nx, self.nz, self.nu
        c, d_end, b = radau_collocation(o.degree)
        h = self.dt_s / o.elements_per_interval
        xs = ca.SX.sym("x_start", nx)
        blk = ca.SX.sym("block", self.w_block)
        dem = ca.SX.sym("demand")
        xsc, zsc = ca.DM(self.x_scale), ca.DM(self.z_scale)
        u = ca.DM(self.u_lo) + ca.DM(self.u_hi - self.u_lo) * blk[:nu]
        xcol = ca.reshape(blk[nu : nu + self.m * nx], nx, self.m)
        zcol = ca.reshape(blk[nu + self.m * nx :], nz, self.m)
        q_idx = [QUADRATURE_NAMES.index(name) for name in ENERGY_NAMES]
        coll, paths, energy = [], [], ca.SX.zeros(len(ENERGY_NAMES))
        x_prev = xs
        for e in range(o.elements_per_interval):
            pts = [x_prev] + [xcol[:, e * o.degree + j] for j in range(o.degree)]
            for j in range(o.degree):
                x_j, z_j = xsc * pts[j + 1], zsc * zcol[:, e * o.degree + j]
                ode, alg = fn.dae(x_j, z_j, u, dem)
                slope = sum(c[r, j] * pts[r] for r in range(o.degree + 1))
                coll += [slope - h * ode / xsc, alg]
                y = fn.outputs(x_j, z_j, u, dem)
                paths += [y[i] / scale for i, _, _, scale in self.path_rows]
                q = fn.quadrature(x_j, z_j, u, dem)
                energy += h * b[j] * ca.vertcat(*[q[i] for i in q_idx])
            x_prev = sum(d_end[r] * pts[r] for r in range(o.degree + 1))  # = last point for Radau
        return ca.Function("enmpc_interval", [xs, blk, dem], [ca.vertcat(*coll, *paths), x_prev, energy],
                           ["x_start", "block", "demand"], ["residual", "x_end", "energy"])

    def _formulate(self):
        o, n, nu, nx, bw = self.options, self.n, self.nu, self.nx, self.w_block
        w = ca.MX.sym("w", self.n_w)
        # Parameters: scaled x0, prices, previous inputs (scaled to [0, 1]), demand, terminal tank and sump targets
        # [mol], weight, the valuation's coefficients (`valuation_coefficients`). The targets and the valuation are
        # parameters so one NLP serves every day and every re-solve.
        p = ca.MX.sym("p", nx + n + nu + 4 + N_VALUATION)
        x0, prices, u_prev = p[:nx], p[nx : nx + n], p[nx + n : nx + n + nu]
        demand, weight = p[nx + n + nu], p[nx + n + nu + 3]
        targets = {"tank": p[nx + n + nu + 1], "sump": p[nx + n + nu + 2]}
        valuation = p[nx + n + nu + 4 :]
        blocks = ca.reshape(w[: n * bw], bw, n)
        x_ends = blocks[self._x_end_offset : self._x_end_offset + nx, :]
        starts = ca.horzcat(x0, x_ends[:, : n - 1])  # x_start of interval k is x_end of interval k - 1
        residual, _, energy = self._interval.map(n)(starts, blocks, demand)
        coef = weight * prices / J_PER_MWH  # objective weight of each interval's net energy [1/J]
        f_energy = ca.dot(coef, energy[3, :].T)
        moves = ca.horzcat(u_prev, blocks[:nu, :])
        f_rest = weight * o.move_weight * ca.sumsqr(moves[:, 1:] - moves[:, :-1])
        g_rest = []
        if o.terminal == "valued":
            # The scorer's charge for an end-of-day deviation d [mol] (`benchmark.metrics.inventory_value`) is
            # −mid · d + half · |d|. At a positive price half >= 0 and |d| is a slack >= ±d (an exact LP
            # epigraph); at a negative price the charge is concave in d and |d| is smoothed instead.
            for i, attr in enumerate(self.terminal_states):
                idx = getattr(self.layout, attr)
                dev = (x_ends[idx, n - 1] * self.x_scale[idx] - targets[attr]) / _SLACK_SCALE_MOL
                slack = w[n * bw + i]
                mid, pos, neg = (valuation[3 * TERMINAL_STATES.index(attr) + j] for j in range(3))
                smooth_abs = ca.sqrt(dev * dev + _ABS_SMOOTHING**2) - _ABS_SMOOTHING
                f_rest += weight * _SLACK_SCALE_MOL * (-mid * dev + pos * slack + neg * smooth_abs)
                g_rest += [dev + slack, slack - dev]
        g_rest = ca.vertcat(*g_rest)
        nlp = {"x": w, "p": p, "f": f_energy + f_rest, "g": ca.vertcat(ca.vec(residual), g_rest)}
        self._cost_fn = ca.Function("enmpc_cost", [w, p], [f_energy / weight, energy])
        if o.derivatives != "structured":
            return nlp, {}
        return nlp, self._structured_derivatives(nlp, starts, blocks, demand, coef, f_rest, g_rest)

    def _structured_derivatives(self, nlp, starts, blocks, demand, coef, f_rest, g_rest) -> dict[str, ca.Function]:
        """Jacobian, gradient and Hessian of the NLP assembled from per-interval SX derivatives.

        With v_k = (x_start_k, block_k) and the constant selection v = P w, the collocation Jacobian is
        blockdiag(∂R_k/∂v_k) P, the energy gradient Pᵀ (c_k ∇E_k) and the Hessian Pᵀ blockdiag(∇²L_k) P.
        """
        n, nx, bw, nr = self.n, self.nx, self.w_block, self.g_block
        w, p, g = nlp["x"], nlp["p"], nlp["g"]
        xs, blk, dem = ca.SX.sym("xs", nx), ca.SX.sym("blk", bw), ca.SX.sym("dem")
        sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", nr)
        v = ca.vertcat(xs, blk)
        r, _, e = self._interval(xs, blk, dem)
        jac = ca.Function("interval_jac", [xs, blk, dem], [ca.jacobian(r, v)])
        grad = ca.Function("interval_grad", [xs, blk, dem], [ca.gradient(e[3], v)])
        lag = sigma * e[3] + ca.dot(lam, r)
        hess = ca.Function("interval_hess", [xs, blk, dem, sigma, lam], [ca.hessian(lag, v)[0]])
        nv = nx + bw
        rows, cols = [], []
        for k in range(n):
            if k > 0:  # interval 0 starts at the parameter x0
                rows += range(k * nv, k * nv + nx)
                cols += range((k - 1) * bw + self._x_end_offset, (k - 1) * bw + self._x_end_offset + nx)
            rows += range(k * nv + nx, (k + 1) * nv)
            cols += range(k * bw, (k + 1) * bw)
        sel = ca.DM(ca.Sparsity.triplet(n * nv, self.n_w, rows, cols), 1.0)
        splits = list(range(0, n * nv + 1, nv))

        def blockdiag(mapped: ca.MX) -> ca.MX:
            return ca.diagcat(*ca.horzsplit(mapped, splits))

        jac_g = ca.vertcat(ca.mtimes(blockdiag(jac.map(n)(starts, blocks, demand)), sel), ca.jacobian(g_rest, w))
        grad_e = ca.vec(grad.map(n)(starts, blocks, demand) * ca.repmat(coef.T, nv, 1))
        grad_f = ca.mtimes(sel.T, grad_e) + ca.gradient(f_rest, w)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
        lam_r = ca.reshape(lam_g[: n * nr], nr, n)
        h_blocks = blockdiag(hess.map(n)(starts, blocks, demand, lam_f * coef.T, lam_r))
        lagrangian_rest = lam_f * f_rest + ca.dot(lam_g[n * nr :], g_rest)
        hess_l = ca.mtimes([sel.T, h_blocks, sel]) + ca.hessian(lagrangian_rest, w)[0]
        return {
            "grad_f": ca.Function("nlp_grad_f", [w, p], [nlp["f"], grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("nlp_jac_g", [w, p], [g, jac_g], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [ca.triu(hess_l)],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
        }

    def _static_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n, m = self.n, self.m
        lbx_blk = np.full(self.w_block, -np.inf)
        ubx_blk = np.full(self.w_block, np.inf)
        lbx_blk[: self.nu], ubx_blk[: self.nu] = 0.0, 1.0
        # Holdups and temperatures are positive; the bound keeps Ipopt out of the log/power domain errors.
        lbx_blk[self.nu :] = 0.0
        for attr, lo, hi in self.state_bounds:
            idx = getattr(self.layout, attr)
            cols = self.nu + np.arange(m) * self.nx + idx
            lbx_blk[cols], ubx_blk[cols] = lo / self.x_scale[idx], hi / self.x_scale[idx]
        lbx = np.append(np.tile(lbx_blk, n), np.zeros(self.n_global))
        ubx = np.append(np.tile(ubx_blk, n), np.full(self.n_global, _SLACK_MAX))
        n_coll = m * (self.nx + self.nz)
        path_lo = np.tile([lo / s for _, lo, _, s in self.path_rows], m)
        path_hi = np.tile([hi / s for _, _, hi, s in self.path_rows], m)
        lbg_blk = np.concatenate([np.zeros(n_coll), path_lo])
        ubg_blk = np.concatenate([np.zeros(n_coll), path_hi])
        n_rest = 2 * self.n_global
        lbg = np.append(np.tile(lbg_blk, n), np.zeros(n_rest))
        ubg = np.append(np.tile(ubg_blk, n), np.full(n_rest, np.inf))
        return lbx, ubx, lbg, ubg
