"""The LMPC's prediction model: the plant's exact linearisation, tank dropped, log impurity, optionally reduced,
and the condensed output predictions over the horizon."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.plant import (
    OUTPUT_NAMES,
    DiscreteLinearModel,
    LinearModel,
    PlantParameters,
    PlantState,
    linearise,
    plant_functions,
)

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
class PredictionModel:
    """The QP's discrete model in its own coordinates q (the full state without the tank, or a reduced basis).

    q+ = A q + B (u - u0) + offset;  y = y0 + C q + D (u - u0), with y the CONTROLLED_OUTPUTS in model space.
    ``projection`` is W with q = W (x - x0) for a reduced model, None for the full one (q = x - x0).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    offset: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    u0: np.ndarray
    projection: np.ndarray | None = None


def discrete_output_model(params: PlantParameters, state: PlantState, inputs: np.ndarray, demand_mol_s: float,
                          dt_s: float) -> DiscreteLinearModel:
    """Zero-order-hold model of the controlled outputs (impurity as log ppm) at (state, inputs), tank dropped."""
    lin = linearise(params, state, inputs, demand_mol_s)
    lin = _without_tank(lin, plant_functions(params).layout.tank)
    rows = list(_OUTPUT_ROWS)
    c, d, y0 = lin.c[rows], lin.d[rows], lin.y0[rows]
    imp = max(y0[1], IMPURITY_FLOOR_PPM)  # d log(imp) = d imp / imp
    c[1], d[1], y0[1] = c[1] / imp, d[1] / imp, np.log(imp)
    lin = LinearModel(a=lin.a, b=lin.b, c=c, d=d, f0=lin.f0, y0=y0, x0=lin.x0, u0=lin.u0)
    return lin.discretise(dt_s)


def _without_tank(lin: LinearModel, tank: int) -> LinearModel:
    """Drop the product tank (its state feeds nothing but the tank output)."""
    keep = np.array([i for i in range(lin.a.shape[0]) if i != tank])
    return LinearModel(
        a=lin.a[np.ix_(keep, keep)], b=lin.b[keep], c=lin.c[:, keep], d=lin.d, f0=lin.f0[keep],
        y0=lin.y0, x0=lin.x0[keep], u0=lin.u0,
    )


def reduction_basis(m: DiscreteLinearModel, input_range: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Balanced basis of the model with inputs scaled by their range and outputs by OUTPUT_SCALES."""
    return balanced_basis(m.a, m.b * input_range, m.c / OUTPUT_SCALES[:, None], order)


def prediction_model(m: DiscreteLinearModel, basis: tuple[np.ndarray, np.ndarray] | None) -> PredictionModel:
    """The model in the reduced coordinates of ``basis`` = (V, W), or unchanged for None."""
    if basis is None:
        return PredictionModel(a=m.a, b=m.b, c=m.c, d=m.d, offset=m.offset, x0=m.x0, y0=m.y0, u0=m.u0)
    v, w = basis
    return PredictionModel(a=w @ m.a @ v, b=w @ m.b, c=m.c @ v, d=m.d, offset=w @ m.offset, x0=m.x0, y0=m.y0,
                           u0=m.u0, projection=w)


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


@dataclass(frozen=True)
class HorizonPredictions:
    """The model's end-of-interval output predictions over the horizon, y_j - y0 = Γ[j] Δu + free[j], with
    Δu = u - u_lin, split into what depends on the model only and the state deviation dx0 (so that a kept model
    costs one product per decision): free = offset_response + state_response dx0.

    x_{j+1} = A x_j + B Δu_j + offset;  y_j = C x_{j+1} + D Δu_j (the output the episode records for interval
    j). Γ is horizon·ny × horizon·nu, block lower triangular; state_response stacks C A^(j+1).
    """

    gamma: np.ndarray
    offset_response: np.ndarray
    state_response: np.ndarray

    def free(self, dx0: np.ndarray) -> np.ndarray:
        return self.offset_response + self.state_response @ dx0


def horizon_predictions(m: PredictionModel, horizon: int) -> HorizonPredictions:
    n, ny, nu = m.a.shape[0], m.c.shape[0], m.b.shape[1]
    # Blocks k = 0..horizon of `rows` hold C A^k, filled by doubling (the first s blocks times A^s give the next
    # s): log2(horizon) products with powers of A rather than horizon small ones, whose cost is the call, not
    # the flops. One product with [B, offset] then gives every Markov parameter and the offset's response.
    rows = np.empty(((horizon + 1) * ny, n))
    rows[:ny] = m.c
    power, filled = m.a, 1
    while filled < horizon:
        count = min(filled, horizon - filled)
        rows[filled * ny:(filled + count) * ny] = rows[:count * ny] @ power
        filled += count
        if filled < horizon:
            power = power @ power
    rows[horizon * ny:] = rows[(horizon - 1) * ny:horizon * ny] @ m.a
    response = (rows[:horizon * ny] @ np.column_stack([m.b, m.offset])).reshape(horizon, ny, nu + 1)
    offset_response = np.cumsum(response[:, :, nu], axis=0).ravel()  # x_{j+1} holds sum_{k<=j} A^k offset
    # Block (j, i) of Γ is C A^(j-i) B for i <= j (plus D on the diagonal), zero above: index a zero block there.
    markov = np.concatenate([response[:, :, :nu], np.zeros((1, ny, nu))])
    lag = np.subtract.outer(np.arange(horizon), np.arange(horizon))
    blocks = markov[np.where(lag >= 0, lag, horizon)]
    blocks[np.arange(horizon), np.arange(horizon)] += m.d
    gamma = blocks.transpose(0, 2, 1, 3).reshape(horizon * ny, horizon * nu)
    return HorizonPredictions(gamma=gamma, offset_response=offset_response, state_response=rows[ny:])


def prediction_matrices(m: PredictionModel, dx0: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Γ and free of `HorizonPredictions` for the state deviation dx0."""
    p = horizon_predictions(m, horizon)
    return p.gamma, p.free(dx0)
