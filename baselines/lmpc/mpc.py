"""The LMPC itself: successive (or fixed) linearisation, the condensed QP's data, one decision per interval."""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from baselines.lmpc.model import (
    CONTROLLED_OUTPUTS,
    SOFT_OUTPUTS,
    PredictionModel,
    discrete_output_model,
    from_model_outputs,
    output_limits,
    prediction_matrices,
    prediction_model,
    reduction_basis,
    to_model_outputs,
)
from baselines.lmpc.options import LmpcOptions
from baselines.lmpc.qp import CondensedQp, QpData, QpResult, qp_structure
from benchmark.plant import PlantParameters, PlantState, evaluate_outputs, plant_functions, target_calculator
from benchmark.plant import operating_point as plant_operating_point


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


class Lmpc:
    """Setpoint-tracking linear MPC on the shared plant; see the package docstring for the formulation."""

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
        self.structure = qp_structure(self.options, lower, upper, self.reference_inputs)
        self.qp = CondensedQp(self.options, self.structure)
        self._reference_model = self._discrete_model(self.reference_state, self.reference_inputs)
        self._basis = (reduction_basis(self._reference_model, self.input_range, self.options.reduced_order)
                       if self.options.reduced_order else None)
        self._fixed: PredictionModel | None = (prediction_model(self._reference_model, self._basis)
                       if self.options.linearisation == "fixed" else None)

    # ----- model -----------------------------------------------------------------------------------------
    def _discrete_model(self, state: PlantState, inputs: np.ndarray):
        return discrete_output_model(self.params, state, inputs, self.demand_mol_s, self.options.dt_s)

    def _state_without_tank(self, state: PlantState) -> np.ndarray:
        return np.delete(state.x, self.layout.tank)

    # ----- QP data ---------------------------------------------------------------------------------------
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
            # One target-calculator look-up per distinct setpoint: a held setpoint repeats over the whole horizon
            # (measured: 0.92 -> 0.09 ms per call at horizon 16, of an RL-LMPC step of ≈5 ms).
            outputs = {sp: to_model_outputs(np.array([self.calculator.outputs(sp)[n] for n in CONTROLLED_OUTPUTS]))
                       for sp in dict.fromkeys(map(float, setpoints))}
            refs = np.array([outputs[float(sp)] for sp in setpoints])
            # Block i holds the input from step i on (the last block to the horizon's end).
            inputs = {sp: self.calculator.inputs(sp) for sp in dict.fromkeys(map(float, setpoints[:nc]))}
            block_inputs = [inputs[float(setpoints[i])] for i in range(nc)]
            v_target = np.concatenate([(u - self.reference_inputs) / self.input_range for u in block_inputs])
        refs[:, 0] = setpoints
        return refs.ravel(), v_target

    def qp_data(self, state: PlantState, previous_inputs: np.ndarray, product_setpoint: float | np.ndarray
                ) -> QpData:
        """Condensed QP for the state, previous input and product setpoint (scalar or over the horizon)."""
        o, st = self.options, self.structure
        u_prev = np.asarray(previous_inputs, dtype=float)
        if o.linearisation == "successive":
            model = prediction_model(self._discrete_model(state, u_prev), self._basis)
            dx0 = np.zeros(model.a.shape[0])
            bias = np.zeros(4)
        else:
            model = self._fixed
            dx = self._state_without_tank(state) - model.x0
            dx0 = dx if model.projection is None else model.projection @ dx
            # Output bias: measured outputs minus the model's, held over the horizon (offset-free tracking).
            y_meas = evaluate_outputs(self.params, state, u_prev, self.demand_mol_s)
            y_model = model.y0 + model.c @ dx0 + model.d @ (u_prev - model.u0)
            bias = to_model_outputs(np.array([y_meas[nm] for nm in CONTROLLED_OUTPUTS])) - y_model
        gamma_full, free_full = prediction_matrices(model, dx0, o.horizon)
        gamma_u = gamma_full @ st.blocking  # physical inputs of the nc blocks -> outputs
        scale = np.tile(self.input_range, o.control_horizon)
        gamma = gamma_u * scale  # per scaled input v
        n = o.horizon
        u_ref_minus_lin = np.tile(self.reference_inputs - model.u0, o.control_horizon)
        free = np.tile(model.y0 + bias, n) + free_full + gamma_u @ u_ref_minus_lin
        refs, v_target = self._targets(self._setpoint_vector(product_setpoint))
        g_track = st.w_track[:, None] * gamma
        f_track = st.w_track * (free - refs)
        g_soft = gamma[st.soft_rows] / st.soft_scale[:, None]
        soft_free = free[st.soft_rows]
        soft_lo = (np.tile(self.soft_lower, n) - soft_free) / st.soft_scale
        soft_hi = (np.tile(self.soft_upper, n) - soft_free) / st.soft_scale
        v_prev = (u_prev - self.reference_inputs) / self.input_range
        return QpData(g_track=g_track, f_track=f_track, g_soft=g_soft, soft_lo=soft_lo, soft_hi=soft_hi,
                      v_prev=v_prev, v_target=v_target, gamma=gamma, free=free)

    # ----- solving ---------------------------------------------------------------------------------------
    def cvxpy_problem(self) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        """The DPP-parametrised cvxpy form of the same QP (built once, on first use)."""
        return self.qp.cvxpy_problem()

    def solve_qp(self, data: QpData, backend: str | None = None) -> QpResult:
        return self.qp.solve(data, backend)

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

