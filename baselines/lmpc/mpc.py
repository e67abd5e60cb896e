"""The LMPC itself: successive (or fixed) linearisation, the condensed QP's data, one decision per interval."""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from baselines.lmpc.model import (
    CONTROLLED_OUTPUTS,
    SOFT_OUTPUTS,
    HorizonPredictions,
    PredictionModel,
    discrete_output_model,
    from_model_outputs,
    horizon_predictions,
    output_limits,
    prediction_model,
    reduction_basis,
    to_model_outputs,
)
from baselines.lmpc.options import LmpcOptions
from baselines.lmpc.qp import CondensedQp, QpData, QpResult, qp_structure
from benchmark.plant import PlantParameters, PlantState, evaluate_outputs, plant_functions, target_calculator
from benchmark.plant import operating_point as plant_operating_point


@dataclass(frozen=True)
class _ModelMatrices:
    """What the QP takes from a prediction model alone, kept with the model (see LmpcOptions.relinearise_tol)."""

    model: PredictionModel
    predictions: HorizonPredictions
    gamma_u: np.ndarray  # physical inputs of the control-horizon blocks -> outputs
    gamma: np.ndarray  # per scaled input v
    g_track: np.ndarray
    g_soft: np.ndarray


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
        # Reference-state magnitudes that make the re-linearisation distance relative (every entry is a holdup
        # or a component holdup, > 0 at a steady state).
        self._state_scale = np.abs(self._state_without_tank(self.reference_state))
        self._matrices: _ModelMatrices | None = None

    def reset(self) -> None:
        """Forget the kept model and QP solver, so that an episode's decisions do not depend on earlier ones'
        (a kept solver's solutions differ from a new one's by round-off; an environment reset with a seed must
        repeat its steps exactly)."""
        self._matrices = None
        self.qp.reset()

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

    def linearisation_distance(self, model: PredictionModel, state: PlantState, inputs: np.ndarray) -> float:
        """How far (state, inputs) lie from the model's linearisation point: the largest state change relative to
        the reference steady state's value of that state, or input change relative to the input range."""
        dx = np.abs(self._state_without_tank(state) - model.x0) / self._state_scale
        du = np.abs(np.asarray(inputs, dtype=float) - model.u0) / self.input_range
        return float(max(dx.max(), du.max()))

    def _model_matrices(self, state: PlantState, u_prev: np.ndarray) -> _ModelMatrices:
        """The prediction model's QP matrices: the fixed model's, or those of the successive linearisation at
        (state, u_prev), kept while the point stays within ``relinearise_tol`` of the last one."""
        o, st = self.options, self.structure
        kept = self._matrices
        if o.linearisation == "fixed":
            model = self._fixed
        elif kept is not None and self.linearisation_distance(kept.model, state, u_prev) <= o.relinearise_tol:
            model = kept.model
        else:
            model = prediction_model(self._discrete_model(state, u_prev), self._basis)
        if kept is not None and kept.model is model:
            return kept
        predictions = horizon_predictions(model, o.horizon)
        gamma_u = predictions.gamma @ st.blocking
        gamma = gamma_u * np.tile(self.input_range, o.control_horizon)
        self._matrices = _ModelMatrices(model=model, predictions=predictions, gamma_u=gamma_u, gamma=gamma,
                                        g_track=st.w_track[:, None] * gamma,
                                        g_soft=gamma[st.soft_rows] / st.soft_scale[:, None])
        return self._matrices

    def qp_data(self, state: PlantState, previous_inputs: np.ndarray, product_setpoint: float | np.ndarray
                ) -> QpData:
        """Condensed QP for the state, previous input and product setpoint (scalar or over the horizon)."""
        o, st = self.options, self.structure
        u_prev = np.asarray(previous_inputs, dtype=float)
        mats = self._model_matrices(state, u_prev)
        model = mats.model
        # Zero when the successive linearisation is at this very state; else the state's distance from its point.
        dx = self._state_without_tank(state) - model.x0
        dx0 = dx if model.projection is None else model.projection @ dx
        bias = np.zeros(4)
        if o.linearisation == "fixed":
            # Output bias: measured outputs minus the model's, held over the horizon (offset-free tracking).
            y_meas = evaluate_outputs(self.params, state, u_prev, self.demand_mol_s)
            y_model = model.y0 + model.c @ dx0 + model.d @ (u_prev - model.u0)
            bias = to_model_outputs(np.array([y_meas[nm] for nm in CONTROLLED_OUTPUTS])) - y_model
        n = o.horizon
        u_ref_minus_lin = np.tile(self.reference_inputs - model.u0, o.control_horizon)
        free = np.tile(model.y0 + bias, n) + mats.predictions.free(dx0) + mats.gamma_u @ u_ref_minus_lin
        refs, v_target = self._targets(self._setpoint_vector(product_setpoint))
        f_track = st.w_track * (free - refs)
        soft_free = free[st.soft_rows]
        soft_lo = (np.tile(self.soft_lower, n) - soft_free) / st.soft_scale
        soft_hi = (np.tile(self.soft_upper, n) - soft_free) / st.soft_scale
        v_prev = (u_prev - self.reference_inputs) / self.input_range
        return QpData(g_track=mats.g_track, f_track=f_track, g_soft=mats.g_soft, soft_lo=soft_lo, soft_hi=soft_hi,
                      v_prev=v_prev, v_target=v_target, gamma=mats.gamma, free=free)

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

