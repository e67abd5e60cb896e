"""Linear MPC tracking a product-flow setpoint on the shared plant (the top-down layer's tracking controller).

Model: the exact linearisation of the plant DAE (``linearise``, algebraics eliminated), discretised with a
zero-order hold at the LMPC sample time. By default it is re-linearised at the current state and previous
input before every solve (successive linearisation): the model is then exact to first order where the plant
is, which matters because impurity is strongly nonlinear in xi_top and the product flow is bilinear in the
inputs. The product tank is dropped from the QP model: its dynamics are exactly production - demand, which the
scheduler, not the LMPC, looks after. The sump holdup (an integrator) stays in the model and is tracked
through the drain.

State information: the LMPC uses the simulator state from the observation (perfect state information, the same
for every controller in the suite), projected onto the reduced coordinates when a reduced model is chosen.

QP (condensed: the predicted outputs are an affine function of the inputs, so only inputs and slacks are
variables): tracking of product, impurity, dT_IRC and sump holdup towards the setpoint and the target
calculator's economic steady state at that setpoint (``operating_point = "economic"``, the default; the seed's
nominal values with ``"nominal"``), input-move costs and a small regularisation of the inputs towards the
target's inputs, hard input bounds, and the Table-1
output constraints (impurity, dT_IRC, sump) as soft constraints with one slack per output and step, penalised
linearly (exact penalty) and quadratically. Outputs are predicted at the end of each interval, where the
episode scores them. The same matrices are solved either by PIQP directly (dense, the default) or through a
DPP-parametrised cvxpy problem with PIQP.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, fields
from functools import cache
from typing import Any

import cvxpy as cp
import numpy as np
import piqp
import scipy.linalg

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.plant import (
    OUTPUT_NAMES,
    LinearModel,
    PlantParameters,
    PlantState,
    evaluate_outputs,
    linearise,
    plant_functions,
    steady_state,
    target_calculator,
)
from benchmark.plant import operating_point as plant_operating_point
from benchmark.scenarios import Scenario

# Outputs the LMPC predicts, in this order; the last three are the soft-constrained Table-1 outputs.
CONTROLLED_OUTPUTS = ("product_mol_s", "impurity_ppm", "dt_irc_k", "sump_holdup_mol")
SOFT_OUTPUTS = CONTROLLED_OUTPUTS[1:]
_OUTPUT_ROWS = tuple(OUTPUT_NAMES.index(n) for n in CONTROLLED_OUTPUTS)
# The QP models log(impurity): impurity is close to exponential in the reflux fraction, and the log-linear
# model cuts the worst one-step impurity prediction error over setpoint steps spanning the product range from
# 385 to 150 ppm (measured in closed loop). Impurities are floored at 1 ppm before the log.
IMPURITY_FLOOR_PPM = 1.0
# Scales that make the model outputs O(1) in the QP: a product error of 1 mol/s, a factor e in impurity (618
# ppm nominal -> 1680 ppm), 1 K dT_IRC and 5000 mol sump holdup (nominal to bound) count alike before
# weighting.
OUTPUT_SCALES = np.array([1.0, 1.0, 1.0, 5000.0])
# Impurity back-off of the product range's upper end: its steady state keeps 10 % below the 1500 ppm bound,
# room for the transients of a setpoint step and for linearisation error.
RANGE_IMPURITY_FRACTION = 0.9
BACKENDS = ("piqp", "cvxpy")
LINEARISATIONS = ("successive", "fixed")


def to_model_outputs(y: np.ndarray) -> np.ndarray:
    """Physical controlled outputs (..., CONTROLLED_OUTPUTS) -> the QP's outputs (impurity as log ppm)."""
    m = np.array(y, dtype=float, copy=True)
    m[..., 1] = np.log(np.maximum(m[..., 1], IMPURITY_FLOOR_PPM))
    return m


def from_model_outputs(m: np.ndarray) -> np.ndarray:
    y = np.array(m, dtype=float, copy=True)
    y[..., 1] = np.exp(y[..., 1])
    return y


def output_limits() -> dict[str, tuple[float, float]]:
    """Table-1 path bounds of the soft-constrained outputs, from the shared constraint table."""
    table = {c.output: (c.lower, c.upper) for c in PATH_CONSTRAINTS}
    missing = [n for n in SOFT_OUTPUTS if n not in table]
    if missing:
        raise ValueError(f"benchmark.constraints.PATH_CONSTRAINTS lacks bounds for {missing}")
    return {n: table[n] for n in SOFT_OUTPUTS}


@dataclass(frozen=True)
class LmpcOptions:
    """LMPC configuration; every default with its reason.

    horizon: 16 intervals (4 h). The slowest stable mode is ≈685 s, so 4 h sees every transient settle, and
    the sump integrator drifts visibly within it; horizons of 8 or 24 gave the same closed loop (measured on
    steps across the range: same settling, impurity peak within 1 ppm, sump within 12 mol).
    control_horizon: 4 free input moves, then the last input is held (move blocking): keeps the QP to 16 input
    variables, which is what makes a sub-millisecond QP possible; the plant settles within 2 intervals anyway.
    dt_s: 900 s, the control interval of the suite.
    linearisation: "successive" re-linearises at the current state and previous input each solve (≈1-2 ms
    with the discretisation). It predicts impurity far better than "fixed" (the reference point's model plus an
    output-bias correction): worst one-step impurity error 155 vs 542 ppm, median 0.02 vs 4.6 ppm, over steps
    spanning the range (tests/test_lmpc.py checks this); product tracking is alike with both.
    reduced_order: 0 keeps the full 60-state model (tank dropped). The condensed QP's size does not depend on
    the state dimension, so truncation buys little time; an order >= 2 projects the model on a balanced basis
    computed once at the reference point (the sump integrator, |λ| >= 0.999, kept exactly, the stable part
    balanced-truncated). Off that point order 8 keeps the step responses within 3.5 % and order 6 is
    off by 22 % (measured), hence no truncation by default.
    w_product, w_impurity, w_dt, w_sump: tracking weights on the scaled outputs (OUTPUT_SCALES). The product
    dominates (it is the setpoint); impurity is held more firmly than dT_IRC, which must rise with the load.
    w_move: weights of the scaled input moves (move / input range)², ordered like INPUT_NAMES; they set the
    closed-loop speed: a product step settles in 1-2 intervals (measured), as fast as the column itself
    (composition modes ≤ 685 s) allows at a 15-min sample time; 10x larger weights only add an interval.
    w_input: small regularisation of the scaled inputs towards the target's inputs (economic or nominal); it
    removes the redundancy between air flow and turbine split, which both only set the column vapour flow.
    slack_linear, slack_quadratic: penalties per scaled unit of soft-constraint violation; the linear one is
    an exact penalty (far above any tracking gradient), so violations happen only when they cannot be avoided.
    dt_backoff_k: the QP's dT_IRC band is tightened by this much at each end (constraint back-off). The economic
    targets sit 0.05 K above the 2 K floor at low load; without a back-off a load step from the top of the
    product range to its bottom dipped to 1.95 K on the plant, with 0.1 K it stays at 2.05 K (measured).
    backend: "piqp" (dense condensed QP solved by piqp directly) or "cvxpy" (the same QP through cvxpy +
    PIQP).
    qp_eps_abs, qp_eps_rel: PIQP tolerances, 100x tighter than its defaults: with the defaults a QP whose air
    flow sits on its bound came back 2e-4 (of the input range) off the optimum; these cost ≈1 more iteration.
    qp_max_iter: PIQP iteration limit; hitting it counts as a failed QP.
    """

    horizon: int = 16
    control_horizon: int = 4
    dt_s: float = 900.0
    linearisation: str = "successive"
    reduced_order: int = 0
    w_product: float = 100.0
    w_impurity: float = 1.0
    w_dt: float = 0.1
    w_sump: float = 10.0
    w_move: tuple[float, float, float, float] = (20.0, 20.0, 20.0, 1.0)
    w_input: float = 0.01
    slack_linear: float = 1.0e4
    slack_quadratic: float = 1.0e4
    dt_backoff_k: float = 0.1
    backend: str = "piqp"
    qp_eps_abs: float = 1e-10
    qp_eps_rel: float = 1e-12
    qp_max_iter: int = 250

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"LMPC horizon must be an integer >= 1, got {self.horizon!r}")
        if not (isinstance(self.control_horizon, int) and 1 <= self.control_horizon <= self.horizon):
            raise ValueError(
                f"LMPC control_horizon must be an integer in [1, horizon={self.horizon}], "
                f"got {self.control_horizon!r}"
            )
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"LMPC dt_s must be positive, got {self.dt_s!r}")
        if self.linearisation not in LINEARISATIONS:
            raise ValueError(f"LMPC linearisation must be in {LINEARISATIONS}, got {self.linearisation!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"LMPC backend must be one of {BACKENDS}, got {self.backend!r}")
        if not (isinstance(self.reduced_order, int) and (self.reduced_order == 0 or self.reduced_order >= 2)):
            raise ValueError(
                f"LMPC reduced_order must be 0 (full model) or an integer >= 2, got {self.reduced_order!r}"
            )
        if len(self.w_move) != 4:
            raise ValueError(f"LMPC w_move needs 4 weights (one per input), got {self.w_move!r}")
        weights = (self.w_product, self.w_impurity, self.w_dt, self.w_sump, self.w_input, *self.w_move)
        if not all(np.isfinite(w) and w >= 0 for w in weights) or min(self.w_move) <= 0:
            raise ValueError(
                "LMPC weights must be finite and >= 0, and every w_move > 0 (keeps the QP strictly convex)"
            )
        if not (np.isfinite(self.dt_backoff_k) and 0.0 <= self.dt_backoff_k < 1.0):
            raise ValueError(f"LMPC dt_backoff_k must be in [0, 1) K, got {self.dt_backoff_k!r}")
        if not (self.slack_linear >= 0 and self.slack_quadratic > 0):
            raise ValueError("LMPC slack_linear must be >= 0 and slack_quadratic > 0")
        if not (self.qp_eps_abs > 0 and self.qp_eps_rel >= 0 and self.qp_max_iter >= 1):
            raise ValueError("LMPC qp_eps_abs must be > 0, qp_eps_rel >= 0 and qp_max_iter >= 1")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any]) -> LmpcOptions:
        """Build from an options dict (e.g. a TOML table); unknown names raise ValueError naming the valid."""
        valid = option_names()
        unknown = sorted(set(options) - set(valid))
        if unknown:
            raise ValueError(f"unknown LMPC option(s) {unknown}; valid options: {', '.join(valid)}")
        values = dict(options)
        if "w_move" in values:
            values["w_move"] = tuple(float(v) for v in values["w_move"])
        return cls(**values)


def option_names() -> tuple[str, ...]:
    return tuple(f.name for f in fields(LmpcOptions))


@dataclass(frozen=True)
class LmpcSolution:
    """Inputs to apply, solver health and the predicted controlled outputs (horizon × CONTROLLED_OUTPUTS)."""

    inputs: np.ndarray
    status: str
    failed: bool
    solve_time_s: float  # whole decision: model, matrices and QP
    qp_time_s: float = float("nan")
    iterations: int = 0
    predicted_outputs: np.ndarray | None = None


@dataclass(frozen=True)
class QpData:
    """One condensed QP in scaled inputs v = (u - u_ref) / input range; slacks s >= 0 per soft output, step.

    min ‖G_track v + f_track‖² + ‖W_move (M v - e ⊗ v_prev)‖² + w_input ‖v - v_target‖² + ρ2 ‖s‖² + ρ1 Σ s
    s.t. soft_lo <= G_soft v + s,  G_soft v - s <= soft_hi,  v_lo <= v <= v_hi,  s >= 0.
    ``gamma``/``free`` give the predicted outputs y = free + gamma v (physical units, stacked by step).
    """

    g_track: np.ndarray
    f_track: np.ndarray
    g_soft: np.ndarray
    soft_lo: np.ndarray
    soft_hi: np.ndarray
    v_prev: np.ndarray
    v_target: np.ndarray
    gamma: np.ndarray
    free: np.ndarray


@dataclass(frozen=True)
class _QpResult:
    v: np.ndarray
    status: str
    ok: bool
    iterations: int


@cache
def product_range(params: PlantParameters) -> tuple[float, float]:
    """Product flow [mol/s] the setpoint may span: steady states at the corners of the input box.

    Low end: least air, most turbine flow, most reflux (30 mol/s, 0.1, 0.54). High end: most air, no turbine
    flow and the smallest reflux fraction whose steady-state impurity stays at RANGE_IMPURITY_FRACTION of the
    bound (xi_top = 0.51 alone would exceed 1500 ppm). Both ends are checked against the Table-1 dT_IRC band.
    """
    lower, upper = params.bounds.as_arrays()
    limits = output_limits()
    imp_cap = RANGE_IMPURITY_FRACTION * limits["impurity_ppm"][1]

    def outputs(n_mac: float, xi_tur: float, xi_top: float) -> dict[str, float]:
        state, u = steady_state(params, n_mac, xi_tur, xi_top)
        return evaluate_outputs(params, state, u)

    lo_y = outputs(lower[0], upper[1], upper[2])
    hi_top = upper[2]
    if outputs(upper[0], lower[1], lower[2])["impurity_ppm"] <= imp_cap:
        hi_top = lower[2]
    else:
        lo_top = lower[2]  # impurity falls with xi_top: bisect for imp = cap
        for _ in range(30):
            mid = 0.5 * (lo_top + hi_top)
            if outputs(upper[0], lower[1], mid)["impurity_ppm"] > imp_cap:
                lo_top = mid
            else:
                hi_top = mid
    hi_y = outputs(upper[0], lower[1], hi_top)
    dt_lo, dt_hi = limits["dt_irc_k"]
    for name, y in (("low", lo_y), ("high", hi_y)):
        if not (dt_lo <= y["dt_irc_k"] <= dt_hi and y["impurity_ppm"] <= limits["impurity_ppm"][1]):
            raise ValueError(
                f"the {name} end of the product range violates Table 1 at steady state (dT_IRC "
                f"{y['dt_irc_k']:.3f} K, impurity {y['impurity_ppm']:.0f} ppm): these plant parameters "
                "need a narrower input box"
            )
    return float(lo_y["product_mol_s"]), float(hi_y["product_mol_s"])


def _reduced_linear_model(lin: LinearModel, tank: int) -> LinearModel:
    """Drop the product tank (its state feeds nothing but the tank output)."""
    keep = np.array([i for i in range(lin.a.shape[0]) if i != tank])
    return LinearModel(
        a=lin.a[np.ix_(keep, keep)], b=lin.b[keep], c=lin.c[:, keep], d=lin.d, f0=lin.f0[keep],
        y0=lin.y0, x0=lin.x0[keep], u0=lin.u0,
    )


def balanced_basis(a: np.ndarray, b: np.ndarray, c: np.ndarray, order: int, slow: float = 0.999
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Projection (V, W), W V = I, of a discrete model onto ``order`` states.

    Eigenvalues with |λ| >= ``slow`` (the sump integrator) are split off by an ordered Schur form and a
    Sylvester decoupling and kept exactly; the stable remainder is balanced-truncated (square-root method).
    ``b`` and ``c`` should be scaled so that inputs and outputs are comparable.
    """
    t, z, n_slow = scipy.linalg.schur(a, output="real", sort=lambda re, im: np.hypot(re, im) >= slow)
    n = a.shape[0]
    if order <= n_slow:
        raise ValueError(f"reduced_order {order} must exceed the {n_slow} integrating mode(s) of the model")
    t11, t12, t22 = t[:n_slow, :n_slow], t[:n_slow, n_slow:], t[n_slow:, n_slow:]
    x = scipy.linalg.solve_sylvester(t11, -t22, -t12)  # T11 X - X T22 = -T12 block-diagonalises T
    left = np.eye(n)
    left[:n_slow, n_slow:] = x
    right = np.eye(n)
    right[:n_slow, n_slow:] = -x
    v_all = z @ right  # modal-block coordinates: state = v_all @ q, q = w_all @ state
    w_all = left @ z.T
    a2 = (w_all @ a @ v_all)[n_slow:, n_slow:]
    b2 = (w_all @ b)[n_slow:]
    c2 = (c @ v_all)[:, n_slow:]
    p = scipy.linalg.solve_discrete_lyapunov(a2, b2 @ b2.T)
    q = scipy.linalg.solve_discrete_lyapunov(a2.T, c2.T @ c2)
    lp = _psd_factor(p)
    lq = _psd_factor(q)
    u, sv, vt = np.linalg.svd(lq.T @ lp)
    k = order - n_slow
    s_half = np.diag(sv[:k] ** -0.5)
    t_r = lp @ vt[:k].T @ s_half  # stable-part basis
    ti_r = s_half @ u[:, :k].T @ lq.T
    v = np.hstack([v_all[:, :n_slow], v_all[:, n_slow:] @ t_r])
    w = np.vstack([w_all[:n_slow], ti_r @ w_all[n_slow:]])
    return v, w


def _psd_factor(m: np.ndarray) -> np.ndarray:
    """L with L Lᵀ = M for a symmetric positive semi-definite M (eigen-decomposition: robust to rank loss)."""
    vals, vecs = np.linalg.eigh(0.5 * (m + m.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def prediction_matrices(a, b, c, d, offset, dx0, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """End-of-interval output predictions y_j - y0 = Γ[j] Δu + free[j], j = 0..horizon-1, with Δu = u - u_lin.

    x_{j+1} = A x_j + B Δu_j + offset;  y_j = C x_{j+1} + D Δu_j (the output the episode records for interval
    j). Returns Γ (horizon·ny × horizon·nu, block lower triangular) and free (horizon·ny).
    """
    ny, nu = c.shape[0], b.shape[1]
    markov = []  # C A^m B
    ak_b = b
    for _ in range(horizon):
        markov.append(c @ ak_b)
        ak_b = a @ ak_b
    gamma = np.zeros((horizon * ny, horizon * nu))
    for j in range(horizon):
        for i in range(j + 1):
            gamma[j * ny:(j + 1) * ny, i * nu:(i + 1) * nu] = markov[j - i]
        gamma[j * ny:(j + 1) * ny, j * nu:(j + 1) * nu] += d
    free = np.zeros(horizon * ny)
    x = dx0
    for j in range(horizon):
        x = a @ x + offset
        free[j * ny:(j + 1) * ny] = c @ x
    return gamma, free


class Lmpc:
    """Setpoint-tracking linear MPC on the shared plant; see the module docstring for the formulation."""

    def __init__(
        self, params: PlantParameters, options: LmpcOptions | None = None, demand_mol_s: float | None = None,
        operating_point: str = "economic",
    ) -> None:
        self.params = params
        self.options = options or LmpcOptions()
        self.demand_mol_s = params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
        self.operating_point = operating_point
        self.layout = plant_functions(params).layout
        self.reference_state, self.reference_inputs = plant_operating_point(
            params, operating_point, self.demand_mol_s, params.tank_initial_mol)
        y_ref = evaluate_outputs(params, self.reference_state, self.reference_inputs, self.demand_mol_s)
        # Model-space targets at the reference; per setpoint they come from the target calculator.
        self.targets = to_model_outputs(np.array([y_ref[n] for n in CONTROLLED_OUTPUTS]))
        self.calculator = (target_calculator(params, self.demand_mol_s) if operating_point == "economic"
                           else None)
        lower, upper = params.bounds.as_arrays()
        self.input_lower, self.input_upper = lower, upper
        self.input_range = upper - lower
        limits = output_limits()
        self.soft_lower = to_model_outputs(np.array([0.0, *(limits[n][0] for n in SOFT_OUTPUTS)]))[1:]
        self.soft_upper = to_model_outputs(np.array([0.0, *(limits[n][1] for n in SOFT_OUTPUTS)]))[1:]
        i_dt = SOFT_OUTPUTS.index("dt_irc_k")
        self.soft_lower[i_dt] += self.options.dt_backoff_k
        self.soft_upper[i_dt] -= self.options.dt_backoff_k
        self._structure()
        self._reference_model = self._discrete_model(self.reference_state, self.reference_inputs)
        self._basis = self._reduction_basis() if self.options.reduced_order else None
        self._fixed = self._project(self._reference_model) if self.options.linearisation == "fixed" else None
        self._dense: piqp.DenseSolver | None = None
        self._cvx: tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable] | None = None

    # ----- model -----------------------------------------------------------------------------------------
    def _discrete_model(self, state: PlantState, inputs: np.ndarray):
        lin = linearise(self.params, state, inputs, self.demand_mol_s)
        lin = _reduced_linear_model(lin, self.layout.tank)
        rows = list(_OUTPUT_ROWS)
        c, d, y0 = lin.c[rows], lin.d[rows], lin.y0[rows]
        imp = max(y0[1], IMPURITY_FLOOR_PPM)  # d log(imp) = d imp / imp
        c[1], d[1], y0[1] = c[1] / imp, d[1] / imp, np.log(imp)
        lin = LinearModel(a=lin.a, b=lin.b, c=c, d=d, f0=lin.f0, y0=y0, x0=lin.x0, u0=lin.u0)
        return lin.discretise(self.options.dt_s)

    def _reduction_basis(self) -> tuple[np.ndarray, np.ndarray]:
        m = self._reference_model
        b_scaled = m.b * self.input_range
        c_scaled = m.c / OUTPUT_SCALES[:, None]
        return balanced_basis(m.a, b_scaled, c_scaled, self.options.reduced_order)

    def _project(self, m):
        """(A, B, C, D, offset, x0, y0, u0) in the reduced coordinates (identity if no reduction)."""
        if self._basis is None:
            return m.a, m.b, m.c, m.d, m.offset, m.x0, m.y0, m.u0, None
        v, w = self._basis
        return w @ m.a @ v, w @ m.b, m.c @ v, m.d, w @ m.offset, m.x0, m.y0, m.u0, w

    def _state_without_tank(self, state: PlantState) -> np.ndarray:
        return np.delete(state.x, self.layout.tank)

    # ----- QP data ---------------------------------------------------------------------------------------
    def _structure(self) -> None:
        """Matrices that depend only on the options: blocking, move differences, weights, bounds."""
        o = self.options
        n, nc, nu = o.horizon, o.control_horizon, 4
        blocks = np.minimum(np.arange(n), nc - 1)
        self._blocking = np.kron(np.eye(nc)[blocks], np.eye(nu))  # (n·nu × nc·nu): held inputs after nc moves
        diff = np.eye(nc) - np.eye(nc, k=-1)
        self._move = np.kron(diff, np.eye(nu))  # v_i - v_{i-1}; the first row's v_{-1} enters via v_prev
        self._move_first = np.kron(np.eye(nc)[:, :1], np.eye(nu))
        self._w_move = np.tile(np.sqrt(np.asarray(o.w_move, dtype=float)), nc)
        weights = np.array([o.w_product, o.w_impurity, o.w_dt, o.w_sump])
        self._w_track = np.tile(np.sqrt(weights) / OUTPUT_SCALES, n)
        self._v_lower = np.tile((self.input_lower - self.reference_inputs) / self.input_range, nc)
        self._v_upper = np.tile((self.input_upper - self.reference_inputs) / self.input_range, nc)
        self._n_v = nc * nu
        self._n_s = n * len(SOFT_OUTPUTS)
        self._soft_rows = np.concatenate([j * 4 + np.arange(1, 4) for j in range(n)])
        self._soft_scale = np.tile(OUTPUT_SCALES[1:], n)

    def _setpoint_vector(self, product_setpoint: float | np.ndarray) -> np.ndarray:
        sp = np.atleast_1d(np.asarray(product_setpoint, dtype=float))
        if sp.ndim != 1 or sp.size == 0 or not np.all(np.isfinite(sp)):
            raise ValueError(f"product setpoint must be a finite scalar or 1-D array: {product_setpoint!r}")
        n = self.options.horizon
        return sp[:n] if sp.size >= n else np.concatenate([sp, np.full(n - sp.size, sp[-1])])

    def _targets(self, setpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model-space output targets per step (horizon × 4) and scaled input targets per move block."""
        n, nc = self.options.horizon, self.options.control_horizon
        if self.calculator is None:
            refs = np.tile(self.targets, (n, 1))
            v_target = np.zeros(nc * 4)
        else:
            refs = np.array([to_model_outputs(np.array([self.calculator.outputs(sp)[name]
                                                        for name in CONTROLLED_OUTPUTS])) for sp in setpoints])
            # Block i holds the input from step i on (the last block to the horizon's end).
            block_inputs = [self.calculator.inputs(setpoints[i]) for i in range(nc)]
            v_target = np.concatenate([(u - self.reference_inputs) / self.input_range for u in block_inputs])
        refs[:, 0] = setpoints
        return refs.ravel(), v_target

    def qp_data(self, state: PlantState, previous_inputs: np.ndarray, product_setpoint: float | np.ndarray
                ) -> QpData:
        """Condensed QP for the state, previous input and product setpoint (scalar or over the horizon)."""
        o = self.options
        u_prev = np.asarray(previous_inputs, dtype=float)
        x_full = self._state_without_tank(state)
        if o.linearisation == "successive":
            a, b, c, d, offset, x0, y0, u_lin, w = self._project(self._discrete_model(state, u_prev))
            dx0 = np.zeros(a.shape[0])
            bias = np.zeros(4)
        else:
            a, b, c, d, offset, x0, y0, u_lin, w = self._fixed
            dx = x_full - x0
            dx0 = dx if w is None else w @ dx
            # Output bias: measured outputs minus the model's, held over the horizon (offset-free tracking).
            y_meas = evaluate_outputs(self.params, state, u_prev, self.demand_mol_s)
            y_model = y0 + c @ dx0 + d @ (u_prev - u_lin)
            bias = to_model_outputs(np.array([y_meas[nm] for nm in CONTROLLED_OUTPUTS])) - y_model
        gamma_full, free_full = prediction_matrices(a, b, c, d, offset, dx0, o.horizon)
        gamma_u = gamma_full @ self._blocking  # physical inputs of the nc blocks -> outputs
        scale = np.tile(self.input_range, o.control_horizon)
        gamma = gamma_u * scale  # per scaled input v
        n = o.horizon
        u_ref_minus_lin = np.tile(self.reference_inputs - u_lin, o.control_horizon)
        free = np.tile(y0 + bias, n) + free_full + gamma_u @ u_ref_minus_lin
        refs, v_target = self._targets(self._setpoint_vector(product_setpoint))
        g_track = self._w_track[:, None] * gamma
        f_track = self._w_track * (free - refs)
        g_soft = gamma[self._soft_rows] / self._soft_scale[:, None]
        soft_free = free[self._soft_rows]
        soft_lo = (np.tile(self.soft_lower, n) - soft_free) / self._soft_scale
        soft_hi = (np.tile(self.soft_upper, n) - soft_free) / self._soft_scale
        v_prev = (u_prev - self.reference_inputs) / self.input_range
        return QpData(g_track=g_track, f_track=f_track, g_soft=g_soft, soft_lo=soft_lo, soft_hi=soft_hi,
                      v_prev=v_prev, v_target=v_target, gamma=gamma, free=free)

    # ----- backends --------------------------------------------------------------------------------------
    def _dense_qp(self, data: QpData) -> tuple[np.ndarray, ...]:
        """(P, c, G, h_l, h_u, x_l, x_u) of the QP in z = [v; s]: objective ½ zᵀPz + cᵀz + constant."""
        o = self.options
        nv, ns = self._n_v, self._n_s
        wm = self._w_move[:, None] * self._move
        e_prev = self._w_move * (self._move_first @ data.v_prev)
        p_vv = 2.0 * (data.g_track.T @ data.g_track + wm.T @ wm + o.w_input * np.eye(nv))
        c_v = 2.0 * (data.g_track.T @ data.f_track - wm.T @ e_prev - o.w_input * data.v_target)
        p = np.zeros((nv + ns, nv + ns))
        p[:nv, :nv] = p_vv
        p[nv:, nv:] = 2.0 * o.slack_quadratic * np.eye(ns)
        c = np.concatenate([c_v, np.full(ns, o.slack_linear)])
        eye = np.eye(ns)
        g = np.block([[data.g_soft, eye], [data.g_soft, -eye]])
        h_l = np.concatenate([data.soft_lo, np.full(ns, -np.inf)])
        h_u = np.concatenate([np.full(ns, np.inf), data.soft_hi])
        x_l = np.concatenate([self._v_lower, np.zeros(ns)])
        x_u = np.concatenate([self._v_upper, np.full(ns, np.inf)])
        return p, c, g, h_l, h_u, x_l, x_u

    def _solve_piqp(self, data: QpData) -> _QpResult:
        p, c, g, h_l, h_u, x_l, x_u = self._dense_qp(data)
        solver = piqp.DenseSolver()
        s = solver.settings
        o = self.options
        s.eps_abs, s.eps_rel, s.max_iter, s.num_threads = o.qp_eps_abs, o.qp_eps_rel, o.qp_max_iter, 1
        solver.setup(np.asfortranarray(p), c, G=np.asfortranarray(g), h_l=h_l, h_u=h_u, x_l=x_l, x_u=x_u)
        status = solver.solve()
        ok = status == piqp.PIQP_SOLVED
        z = np.asarray(solver.result.x)
        ok = ok and bool(np.all(np.isfinite(z)))
        return _QpResult(v=z[: self._n_v], status=str(status).split(".")[-1], ok=ok,
                         iterations=int(solver.result.info.iter))

    def cvxpy_problem(self) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        """The DPP-parametrised cvxpy form of the same QP (built once, on first use)."""
        if self._cvx is None:
            self._cvx = self._build_cvxpy()
        return self._cvx

    def _build_cvxpy(self) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        o = self.options
        nv, ns, ny = self._n_v, self._n_s, o.horizon * 4
        par = {
            "g_track": cp.Parameter((ny, nv), name="g_track"),
            "f_track": cp.Parameter(ny, name="f_track"),
            "g_soft": cp.Parameter((ns, nv), name="g_soft"),
            "soft_lo": cp.Parameter(ns, name="soft_lo"),
            "soft_hi": cp.Parameter(ns, name="soft_hi"),
            "v_prev": cp.Parameter(4, name="v_prev"),
            "v_target": cp.Parameter(nv, name="v_target"),
        }
        v = cp.Variable(nv, name="v")
        s = cp.Variable(ns, name="s")
        wm = self._w_move[:, None] * self._move
        moves = wm @ v - cp.multiply(self._w_move, self._move_first @ par["v_prev"])
        objective = (
            cp.sum_squares(par["g_track"] @ v + par["f_track"])
            + cp.sum_squares(moves)
            + o.w_input * cp.sum_squares(v - par["v_target"])
            + o.slack_quadratic * cp.sum_squares(s)
            + o.slack_linear * cp.sum(s)
        )
        soft = par["g_soft"] @ v
        constraints = [
            soft + s >= par["soft_lo"],
            soft - s <= par["soft_hi"],
            v >= self._v_lower,
            v <= self._v_upper,
            s >= 0,
        ]
        return cp.Problem(cp.Minimize(objective), constraints), par, v

    def _solve_cvxpy(self, data: QpData) -> _QpResult:
        problem, par, v = self.cvxpy_problem()
        for name, p in par.items():
            p.value = getattr(data, name)
        try:
            problem.solve(solver=cp.PIQP, eps_abs=self.options.qp_eps_abs, eps_rel=self.options.qp_eps_rel,
                          max_iter=self.options.qp_max_iter)
        except cp.error.SolverError as err:
            nan = np.full(self._n_v, np.nan)
            return _QpResult(v=nan, status=f"solver_error: {err}", ok=False, iterations=0)
        value = v.value
        ok = problem.status == cp.OPTIMAL and value is not None and bool(np.all(np.isfinite(value)))
        stats = problem.solver_stats
        iters = stats.num_iters if stats is not None and stats.num_iters else 0
        return _QpResult(v=np.asarray(value) if value is not None else np.full(self._n_v, np.nan),
                         status=str(problem.status), ok=ok, iterations=int(iters))

    def solve_qp(self, data: QpData, backend: str | None = None) -> _QpResult:
        backend = backend or self.options.backend
        if backend not in BACKENDS:
            raise ValueError(f"LMPC backend must be one of {BACKENDS}, got {backend!r}")
        return self._solve_piqp(data) if backend == "piqp" else self._solve_cvxpy(data)

    def inputs_from_v(self, v: np.ndarray) -> np.ndarray:
        """First block of the scaled solution as physical plant inputs, clipped onto the box (round-off)."""
        u = self.reference_inputs + v[:4] * self.input_range
        return np.clip(u, self.input_lower, self.input_upper)

    # ----- public ----------------------------------------------------------------------------------------
    def solve(self, state: PlantState, previous_inputs: np.ndarray, product_setpoint: float | np.ndarray
              ) -> LmpcSolution:
        """One LMPC decision; a failed or inaccurate QP returns the previous input with failed=True."""
        started = time.perf_counter()
        u_prev = np.clip(np.asarray(previous_inputs, dtype=float), self.input_lower, self.input_upper)
        data = self.qp_data(state, u_prev, product_setpoint)
        t_qp = time.perf_counter()
        result = self.solve_qp(data)
        qp_time = time.perf_counter() - t_qp
        iterations = result.iterations
        if not result.ok:
            return LmpcSolution(inputs=u_prev.copy(), status=result.status, failed=True,
                                solve_time_s=time.perf_counter() - started, qp_time_s=qp_time,
                                iterations=iterations)
        predicted = from_model_outputs((data.free + data.gamma @ result.v).reshape(self.options.horizon, 4))
        return LmpcSolution(inputs=self.inputs_from_v(result.v), status="ok", failed=False,
                            solve_time_s=time.perf_counter() - started, qp_time_s=qp_time,
                            iterations=iterations, predicted_outputs=predicted)


CONTROLLER_OPTIONS = ("setpoint_mol_s", "setpoint_schedule", "preview")


def _check_setpoint(value: float, params: PlantParameters) -> None:
    lo, hi = product_range(params)
    if not lo - 1e-9 <= value <= hi + 1e-9:
        raise ValueError(
            f"product setpoint {value:g} mol/s is outside the feasible range [{lo:.3f}, {hi:.3f}] mol/s"
        )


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
        unknown = sorted(set(opts) - set(option_names()) - set(CONTROLLER_OPTIONS))
        if unknown:
            valid = ", ".join((*CONTROLLER_OPTIONS, *option_names()))
            raise ValueError(f"unknown lmpc controller option(s) {unknown}; valid options: {valid}")
        self.params = config.params
        setpoint = opts.pop("setpoint_mol_s", None)
        schedule = opts.pop("setpoint_schedule", None)
        self.preview = bool(opts.pop("preview", False))
        if setpoint is not None and schedule is not None:
            raise ValueError("give either setpoint_mol_s or setpoint_schedule, not both")
        self.setpoint = None if setpoint is None else float(setpoint)
        self.schedule = None if schedule is None else np.asarray(schedule, dtype=float)
        sched = self.schedule
        if sched is not None and (sched.shape != (96,) or not np.isfinite(sched).all()):
            raise ValueError(f"setpoint_schedule must hold 96 finite values, got shape {self.schedule.shape}")
        for sp in [self.setpoint] if self.schedule is None else self.schedule:
            if sp is not None:
                _check_setpoint(sp, self.params)
        self.options = LmpcOptions.from_mapping(opts)
        self._lmpc: Lmpc | None = None
        self._key: tuple[float, str] | None = None
        self._demand: float | None = None

    def reset(self, scenario: Scenario) -> None:
        if self.setpoint is None and self.schedule is None:
            _check_setpoint(scenario.demand_mol_s, self.params)
        key = (scenario.demand_mol_s, scenario.operating_point)
        if self._lmpc is None or self._key != key:
            self._lmpc = Lmpc(self.params, self.options, scenario.demand_mol_s, scenario.operating_point)
            self._key = key
            self._demand = scenario.demand_mol_s

    def setpoint_at(self, step: int) -> float | np.ndarray:
        if self.schedule is not None:
            k = min(step, len(self.schedule) - 1)
            return self.schedule[k:] if self.preview else float(self.schedule[k])
        return float(self._demand if self.setpoint is None else self.setpoint)

    def act(self, observation: Observation) -> Action:
        if self._lmpc is None:
            raise RuntimeError("LmpcController.act called before reset")
        setpoint = self.setpoint_at(observation.step)
        sol = self._lmpc.solve(observation.state, observation.previous_inputs, setpoint)
        return Action(inputs=sol.inputs, solver_status=sol.status, solver_failed=sol.failed,
                      stats={"qp_time_s": sol.qp_time_s, "qp_iterations": float(sol.iterations)})
