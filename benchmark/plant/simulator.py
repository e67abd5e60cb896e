"""Numeric services on the one plant model: input checks, steady states, the stepper and linearisation."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np
import scipy.linalg

from benchmark.plant.compiled import compiled
from benchmark.plant.model import (
    OUTPUT_NAMES,
    QUADRATURE_NAMES,
    PlantFunctions,
    StateLayout,
    plant_functions,
)
from benchmark.plant.parameters import INPUT_NAMES, NOMINAL_INPUTS, PlantParameters
from benchmark.units import CONTROL_INTERVAL_S


class PlantError(RuntimeError):
    """The plant could not be evaluated (integrator or steady-state failure)."""


@dataclass(frozen=True)
class PlantState:
    """Differential state x and a consistent algebraic state z."""

    x: np.ndarray
    z: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """Outcome of one control interval: the new state, outputs at its end and interval integrals."""

    state: PlantState
    outputs: dict[str, float]
    integrals: dict[str, float]
    dt_s: float

    def mean_power_w(self, name: str) -> float:
        """Interval-average power, e.g. name='net' gives the exact energy over the interval / dt."""
        return self.integrals[f"e_{name}_j"] / self.dt_s


def check_inputs(inputs, params: PlantParameters) -> np.ndarray:
    """Return the inputs as a float vector, or raise ValueError naming the offending input."""
    arr = np.asarray(inputs, dtype=float)
    if arr.shape != (len(INPUT_NAMES),):
        raise ValueError(
            f"plant inputs must have shape ({len(INPUT_NAMES)},) ordered {INPUT_NAMES}, got shape {arr.shape}"
        )
    lower, upper = params.bounds.as_arrays()
    for name, value, lo, hi in zip(INPUT_NAMES, arr, lower, upper, strict=True):
        if not np.isfinite(value):
            raise ValueError(f"plant input {name} is not finite: {value}")
        # A relative tolerance absorbs round-off from solvers that land exactly on a bound.
        slack = 1e-9 * max(1.0, abs(hi - lo))
        if value < lo - slack or value > hi + slack:
            raise ValueError(f"plant input {name} = {value:g} is outside its bounds [{lo:g}, {hi:g}]")
    return np.clip(arr, lower, upper)


def inputs_from_mapping(values: dict[str, float]) -> np.ndarray:
    missing = [n for n in INPUT_NAMES if n not in values]
    if missing:
        raise ValueError(f"missing plant inputs: {missing}; expected {INPUT_NAMES}")
    return np.array([values[n] for n in INPUT_NAMES], dtype=float)


def _initial_guess(params: PlantParameters, lay: StateLayout) -> tuple[np.ndarray, np.ndarray]:
    """A crude column profile from which Newton converges: N2-rich top, air-like liquid at the bottom."""
    n = params.n_stages
    depth = np.linspace(0.0, 1.0, n)
    x = np.zeros(lay.n_x)
    x[lay.tray_holdup()] = 200.0
    x[lay.tray_o2()] = 200.0 * (1e-4 + 0.4 * depth**3)
    x[lay.tray_ar()] = 200.0 * (3e-4 + 0.018 * depth)
    x[lay.kettle : lay.kettle + 3] = [3000.0, 3000.0 * 0.40, 3000.0 * 0.018]
    x[lay.sump : lay.sump + 3] = [params.sump_ref_holdup_mol, 6600.0, 240.0]
    x[lay.tank] = params.tank_initial_mol
    z = np.zeros(lay.n_z)
    z[:n] = 100.2 + 4.0 * depth**2
    z[lay.t_kettle] = 104.5
    z[lay.t_sump] = 96.9
    z[lay.p_top] = 7.9
    return x, z


@cache
def _steady_state_solver(params: PlantParameters) -> ca.Function:
    """Newton solve of 0 = f(x, z, u), 0 = g(x, z, u) with the two integrators pinned.

    The sump holdup and the tank are integrators (docs/plant.md §0.1): the steady state fixes M_S = M_S0 and the tank
    level, and solves for the drain that balances the sump.
    """
    fn = plant_functions(params)
    lay = fn.layout
    free = [i for i in range(lay.n_x) if i not in (lay.sump, lay.tank)]
    w = ca.SX.sym("w", len(free) + 1 + lay.n_z)
    fixed = ca.SX.sym("fixed", 3 + 1 + 1)  # n_mac, xi_tur, xi_top, demand, tank level
    x = ca.SX.zeros(lay.n_x)
    for k, i in enumerate(free):
        x[i] = w[k]
    x[lay.sump] = params.sump_ref_holdup_mol
    x[lay.tank] = fixed[4]
    drain = w[len(free)]
    z = w[len(free) + 1 :]
    u = ca.vertcat(fixed[0], fixed[1], fixed[2], drain)
    ode, alg = fn.dae(x, z, u, fixed[3])
    residual = ca.vertcat(ode[: lay.tank], alg)  # the tank derivative is production - demand, not zero
    g = ca.Function("ss_residual", [w, fixed], [residual])
    return ca.rootfinder("ss", "newton", g, {"abstol": 1e-9, "max_iter": 100, "error_on_fail": False})


def steady_state(
    params: PlantParameters,
    n_mac_mol_s: float = NOMINAL_INPUTS["n_mac_mol_s"],
    xi_tur: float = NOMINAL_INPUTS["xi_tur"],
    xi_top: float = NOMINAL_INPUTS["xi_top"],
    demand_mol_s: float | None = None,
    tank_mol: float | None = None,
) -> tuple[PlantState, np.ndarray]:
    """Steady state for the given column inputs; returns (state, inputs) with the balancing drain in inputs."""
    demand = params.demand_mol_s if demand_mol_s is None else demand_mol_s
    tank = params.tank_initial_mol if tank_mol is None else tank_mol
    fn = plant_functions(params)
    lay = fn.layout
    check_inputs([n_mac_mol_s, xi_tur, xi_top, params.bounds.f_drain_mol_s[0]], params)
    solver = _steady_state_solver(params)
    free = [i for i in range(lay.n_x) if i not in (lay.sump, lay.tank)]
    x0, z0 = _initial_guess(params, lay)
    w0 = np.concatenate([x0[free], [1.0], z0])
    fixed = [n_mac_mol_s, xi_tur, xi_top, demand, tank]
    w = np.asarray(solver(w0, fixed)).ravel()
    x = x0.copy()
    x[free] = w[: len(free)]
    z = w[len(free) + 1 :]
    drain = float(w[len(free)])
    state = PlantState(x=x, z=z)
    inputs = np.array([n_mac_mol_s, xi_tur, xi_top, drain])
    ode, alg = fn.dae(x, z, inputs, demand)
    resid = np.abs(np.concatenate([np.asarray(ode).ravel()[: lay.tank], np.asarray(alg).ravel()]))
    if not np.all(np.isfinite(resid)) or resid.max() > 1e-6:
        raise PlantError(
            f"steady state not found for n_mac={n_mac_mol_s}, xi_tur={xi_tur}, xi_top={xi_top}: "
            f"max residual {resid.max():.3g}"
        )
    return state, inputs


def evaluate_outputs(
    params: PlantParameters, state: PlantState, inputs, demand_mol_s: float | None = None
) -> dict[str, float]:
    demand = params.demand_mol_s if demand_mol_s is None else demand_mol_s
    y = np.asarray(_output_function(params)(state.x, state.z, inputs, demand)).ravel()
    return dict(zip(OUTPUT_NAMES, (float(v) for v in y), strict=True))


@cache
def _output_function(params: PlantParameters) -> ca.Function:
    """The plant's outputs, compiled like the integrator (they are evaluated after every step)."""
    outputs = plant_functions(params).outputs
    args = [ca.SX.sym(outputs.name_in(i), outputs.sparsity_in(i)) for i in range(outputs.n_in())]
    return compiled("plant_outputs", outputs.serialize(),
                    lambda jit: ca.Function("plant_outputs", args, outputs.call(args), jit))


class Stepper:
    """Advances the plant over one interval of piecewise-constant inputs with CasADi IDAS.

    Built once and called many times; IDAS recomputes consistent algebraic states at the start of each interval
    because the algebraics jump with an input step.
    """

    def __init__(self, params: PlantParameters, dt_s: float = CONTROL_INTERVAL_S, rtol: float | None = None,
                 atol: float | None = None) -> None:
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"step length dt_s must be positive and finite, got {dt_s}")
        self.params = params
        self.dt_s = float(dt_s)
        self.functions: PlantFunctions = plant_functions(params)
        self._integrator = _integrator(
            params,
            self.dt_s,
            params.integrator_rtol if rtol is None else rtol,
            params.integrator_atol if atol is None else atol,
        )

    @property
    def layout(self) -> StateLayout:
        return self.functions.layout

    def step(self, state: PlantState, inputs, demand_mol_s: float | None = None) -> StepResult:
        u = check_inputs(inputs, self.params)
        self._check_state(state)
        demand = self.params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
        p = np.concatenate([u, [demand]])
        try:
            res = self._integrator(x0=state.x, z0=state.z, p=p)
        except RuntimeError as err:
            raise PlantError(self._failure_message(state, u, str(err).splitlines()[-1])) from err
        x = np.asarray(res["xf"]).ravel()
        z = np.asarray(res["zf"]).ravel()
        q = np.asarray(res["qf"]).ravel()
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z)) and np.all(np.isfinite(q))):
            raise PlantError(self._failure_message(state, u, "non-finite result"))
        new_state = PlantState(x=x, z=z)
        return StepResult(
            state=new_state,
            outputs=evaluate_outputs(self.params, new_state, u, demand),
            integrals=dict(zip(QUADRATURE_NAMES, (float(v) for v in q), strict=True)),
            dt_s=self.dt_s,
        )

    def _check_state(self, state: PlantState) -> None:
        """Reject states no integrator can start from, naming the offending entry."""
        lay = self.layout
        if state.x.shape != (lay.n_x,) or state.z.shape != (lay.n_z,):
            raise ValueError(f"plant state must have x of shape ({lay.n_x},) and z of shape ({lay.n_z},)")
        if np.isfinite(state.x).all() and (state.x >= 0.0).all():
            return
        names = lay.state_names()
        bad = np.flatnonzero(~np.isfinite(state.x))
        if bad.size:
            raise ValueError(f"plant state {names[bad[0]]} is not finite: {state.x[bad[0]]}")
        bad = np.flatnonzero(state.x < 0.0)
        raise ValueError(f"plant state {names[bad[0]]} is negative: {state.x[bad[0]]:.6g} mol")

    def _failure_message(self, state: PlantState, u: np.ndarray, reason: str) -> str:
        lay = self.layout
        inputs = ", ".join(f"{n}={v:.6g}" for n, v in zip(INPUT_NAMES, u, strict=True))
        holdups = [*range(lay.n_stages), lay.kettle, lay.sump]
        smallest = min(holdups, key=lambda i: state.x[i])
        return (
            f"plant integration over {self.dt_s:g} s failed ({reason}) at inputs {inputs}; state: "
            f"M_sump={state.x[lay.sump]:.6g} mol, N_tank={state.x[lay.tank]:.6g} mol, "
            f"smallest holdup {lay.state_names()[smallest]}={state.x[smallest]:.6g} mol, "
            f"P_top={state.z[lay.p_top]:.6g} bar"
        )


@cache
def _integrator(params: PlantParameters, dt_s: float, rtol: float, atol: float) -> ca.Function:
    fn = plant_functions(params)
    lay = fn.layout
    x = ca.SX.sym("x", lay.n_x)
    z = ca.SX.sym("z", lay.n_z)
    p = ca.SX.sym("p", 5)
    ode, alg = fn.dae(x, z, p[:4], p[4])
    quad = fn.quadrature(x, z, p[:4], p[4])
    dae = {"x": x, "z": z, "p": p, "ode": ode, "alg": alg, "quad": quad}
    opts = {"abstol": atol, "reltol": rtol, "calc_ic": True, "max_num_steps": 20000}
    identity = ca.Function("plant_dae", [x, z, p], [ode, alg, quad]).serialize() + f"|{dt_s}|{opts}"
    return compiled("plant_step", identity,
                    lambda jit: ca.integrator("plant_step", "idas", dae, 0.0, dt_s, {**opts, **jit}))


@dataclass(frozen=True)
class LinearModel:
    """Continuous linearisation dx = A dx + B du, dy = C dx + D du about (x0, z0, u0), with offsets.

    ``f0`` is the state derivative at the point (zero at a steady state except the tank when production differs
    from demand) and ``y0`` the outputs there.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    f0: np.ndarray
    y0: np.ndarray
    x0: np.ndarray
    u0: np.ndarray

    def discretise(self, dt_s: float) -> DiscreteLinearModel:
        """Zero-order-hold discretisation (exact for piecewise-constant inputs) via one matrix exponential."""
        n, m = self.b.shape
        aug = np.zeros((n + m + 1, n + m + 1))
        aug[:n, :n] = self.a
        aug[:n, n : n + m] = self.b
        aug[:n, n + m] = self.f0
        phi = scipy.linalg.expm(aug * dt_s)
        return DiscreteLinearModel(
            a=phi[:n, :n], b=phi[:n, n : n + m], c=self.c, d=self.d, offset=phi[:n, n + m],
            y0=self.y0, x0=self.x0, u0=self.u0, dt_s=dt_s,
        )


@dataclass(frozen=True)
class DiscreteLinearModel:
    """x+ - x0 = A (x - x0) + B (u - u0) + offset;  y - y0 = C (x - x0) + D (u - u0)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    offset: np.ndarray
    y0: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    dt_s: float


@cache
def _jacobians(params: PlantParameters) -> ca.Function:
    """The dense matrix [[f_x f_z f_u f], [g_x g_z g_u 0], [h_x h_z h_u y]] at (x, z, u, p) as one output: one
    array to fill per evaluation (eleven sparse outputs cost more in DM -> NumPy conversion than to evaluate)."""
    fn = plant_functions(params)
    lay = fn.layout
    x = ca.SX.sym("x", lay.n_x)
    z = ca.SX.sym("z", lay.n_z)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", 1)
    ode, alg = fn.dae(x, z, u, p)
    y = fn.outputs(x, z, u, p)
    values = ca.vertcat(ode, ca.SX.zeros(lay.n_z), y)
    jac = ca.horzcat(ca.jacobian(ca.vertcat(ode, alg, y), ca.vertcat(x, z, u)), values)
    return ca.Function("plant_jacobians", [x, z, u, p], [ca.densify(jac)])


class _JacobianBuffer:
    """Evaluates `_jacobians` in place through CasADi's FunctionBuffer: arguments and result live in NumPy arrays
    bound once, so a call converts nothing (≈10x faster than a DM call)."""

    def __init__(self, fn: ca.Function) -> None:
        self._buffer, self._evaluate = fn.buffer()
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._result = np.zeros(fn.size_out(0), order="F")  # CasADi stores dense nonzeros column-major
        self._views = [memoryview(a) for a in self._args] + [memoryview(self._result.reshape(-1, order="F"))]
        for i, view in enumerate(self._views[:-1]):
            self._buffer.set_arg(i, view)
        self._buffer.set_res(0, self._views[-1])

    def __call__(self, *args) -> np.ndarray:
        for buf, value in zip(self._args, args, strict=True):
            buf[:] = value
        self._evaluate()
        return self._result.copy()


_buffers = threading.local()  # a FunctionBuffer's bound arrays are shared state: one set per thread


def _jacobian_buffer(params: PlantParameters) -> _JacobianBuffer:
    cache_ = _buffers.__dict__.setdefault("jacobians", {})
    if params not in cache_:
        cache_[params] = _JacobianBuffer(_jacobians(params))
    return cache_[params]


def linearise(
    params: PlantParameters, state: PlantState, inputs, demand_mol_s: float | None = None
) -> LinearModel:
    """Exact linearisation of the index-1 DAE, algebraics eliminated by the Schur complement."""
    demand = params.demand_mol_s if demand_mol_s is None else demand_mol_s
    u = np.asarray(inputs, dtype=float)
    lay = plant_functions(params).layout
    nx, nz = lay.n_x, lay.n_z
    jac = _jacobian_buffer(params)(state.x, state.z, u, demand)
    g = slice(nx, nx + nz)
    fh = np.r_[0:nx, nx + nz : jac.shape[0]]  # rows of f and h
    xu = np.r_[0:nx, nx + nz : nx + nz + 4]  # columns of x and u
    # [A B; C D] = [f_x f_u; h_x h_u] - [f_z; h_z] g_z⁻¹ [g_x g_u]
    abcd = jac[np.ix_(fh, xu)] - jac[fh, g] @ np.linalg.solve(jac[g, g], jac[g, xu])
    return LinearModel(
        a=abcd[:nx, :nx],
        b=abcd[:nx, nx:],
        c=abcd[nx:, :nx],
        d=abcd[nx:, nx:],
        f0=jac[:nx, -1].copy(),
        y0=jac[nx + nz :, -1].copy(),
        x0=state.x.copy(),
        u0=u.copy(),
    )


def consistent_algebraics(params: PlantParameters, state: PlantState, inputs, demand_mol_s: float | None = None
                          ) -> PlantState:
    """Re-solve g(x, z, u) = 0 for z, e.g. after an input change, starting from the state's z."""
    demand = params.demand_mol_s if demand_mol_s is None else demand_mol_s
    z = np.asarray(_algebraic_solver(params)(state.z, ca.vertcat(state.x, inputs, demand))).ravel()
    return PlantState(x=state.x, z=z)


@cache
def _algebraic_solver(params: PlantParameters) -> ca.Function:
    fn = plant_functions(params)
    lay = fn.layout
    z = ca.SX.sym("z", lay.n_z)
    rest = ca.SX.sym("rest", lay.n_x + 5)
    _, alg = fn.dae(rest[: lay.n_x], z, rest[lay.n_x : lay.n_x + 4], rest[lay.n_x + 4])
    return ca.rootfinder("alg", "newton", ca.Function("g", [z, rest], [alg]), {"abstol": 1e-10})
