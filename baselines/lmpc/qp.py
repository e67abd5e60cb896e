"""The LMPC's condensed QP: its data, its option-only structure and the two backends (PIQP dense, cvxpy + PIQP).

The predicted outputs are an affine function of the inputs, so only the scaled inputs and the slacks are
variables; both backends solve the same matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import piqp

from baselines.lmpc.model import OUTPUT_SCALES, SOFT_OUTPUTS
from baselines.lmpc.options import BACKENDS, LmpcOptions

N_INPUTS = 4
N_OUTPUTS = 4  # CONTROLLED_OUTPUTS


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
class QpResult:
    v: np.ndarray
    status: str
    ok: bool
    iterations: int



@dataclass(frozen=True)
class DenseQp:
    """The QP in z = [v; s]: min ½ zᵀPz + cᵀz s.t. h_l <= G z <= h_u, x_l <= z <= x_u (PIQP's dense form)."""

    p: np.ndarray
    c: np.ndarray
    g: np.ndarray
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray


@dataclass(frozen=True)
class QpStructure:
    """Matrices that depend only on the options and the input box: blocking, move differences, weights, bounds."""

    blocking: np.ndarray  # (n·nu × nc·nu): held inputs after nc moves
    move: np.ndarray  # v_i - v_{i-1}; the first row's v_{-1} enters via v_prev
    move_first: np.ndarray
    w_move: np.ndarray  # square roots of the move weights, per scaled input and block
    w_track: np.ndarray  # square roots of the tracking weights over the output scales, per output and step
    v_lower: np.ndarray
    v_upper: np.ndarray
    soft_rows: np.ndarray  # rows of the soft-constrained outputs in the stacked predictions
    soft_scale: np.ndarray
    n_v: int
    n_s: int


def qp_structure(o: LmpcOptions, input_lower: np.ndarray, input_upper: np.ndarray, reference_inputs: np.ndarray
                 ) -> QpStructure:
    n, nc, nu = o.horizon, o.control_horizon, N_INPUTS
    input_range = input_upper - input_lower
    blocks = np.minimum(np.arange(n), nc - 1)
    diff = np.eye(nc) - np.eye(nc, k=-1)
    weights = np.array([o.w_product, o.w_impurity, o.w_dt, o.w_sump])
    return QpStructure(
        blocking=np.kron(np.eye(nc)[blocks], np.eye(nu)),
        move=np.kron(diff, np.eye(nu)),
        move_first=np.kron(np.eye(nc)[:, :1], np.eye(nu)),
        w_move=np.tile(np.sqrt(np.asarray(o.w_move, dtype=float)), nc),
        w_track=np.tile(np.sqrt(weights) / OUTPUT_SCALES, n),
        v_lower=np.tile((input_lower - reference_inputs) / input_range, nc),
        v_upper=np.tile((input_upper - reference_inputs) / input_range, nc),
        soft_rows=np.concatenate([j * N_OUTPUTS + np.arange(1, N_OUTPUTS) for j in range(n)]),
        soft_scale=np.tile(OUTPUT_SCALES[1:], n),
        n_v=nc * nu,
        n_s=n * len(SOFT_OUTPUTS),
    )


class CondensedQp:
    """Solves QpData by the chosen backend; the PIQP solver is kept between solves, the cvxpy problem is built
    once, on first use."""

    def __init__(self, options: LmpcOptions, structure: QpStructure) -> None:
        self.options, self.structure = options, structure
        self._cvx: tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable] | None = None
        st = structure
        self._wm = st.w_move[:, None] * st.move
        self._move_hessian = self._wm.T @ self._wm + options.w_input * np.eye(st.n_v)
        self._x_l = np.concatenate([st.v_lower, np.zeros(st.n_s)])
        self._x_u = np.concatenate([st.v_upper, np.full(st.n_s, np.inf)])
        self._piqp: piqp.DenseSolver | None = None
        self._g_track = self._g_soft = np.empty(0)  # the matrices behind the kept solver's P and G

    def reset(self) -> None:
        """The next PIQP solve builds a new solver."""
        self._piqp = None

    def dense(self, data: QpData) -> DenseQp:
        """The QP's dense matrices; objective ½ zᵀPz + cᵀz + constant."""
        p, g = self._matrices(data)
        c, h_l, h_u = self._vectors(data)
        return DenseQp(p=p, c=c, g=g, h_l=h_l, h_u=h_u, x_l=self._x_l, x_u=self._x_u)

    def _matrices(self, data: QpData) -> tuple[np.ndarray, np.ndarray]:
        """P and G (Fortran order, as PIQP takes them): they depend on the data only through g_track, g_soft."""
        o, st = self.options, self.structure
        nv, ns = st.n_v, st.n_s
        p = np.zeros((nv + ns, nv + ns), order="F")
        p[:nv, :nv] = 2.0 * (data.g_track.T @ data.g_track + self._move_hessian)
        p[nv:, nv:] = 2.0 * o.slack_quadratic * np.eye(ns)
        eye = np.eye(ns)
        g = np.asfortranarray(np.block([[data.g_soft, eye], [data.g_soft, -eye]]))
        return p, g

    def _vectors(self, data: QpData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o, st = self.options, self.structure
        ns = st.n_s
        e_prev = st.w_move * (st.move_first @ data.v_prev)
        c_v = 2.0 * (data.g_track.T @ data.f_track - self._wm.T @ e_prev - o.w_input * data.v_target)
        c = np.concatenate([c_v, np.full(ns, o.slack_linear)])
        h_l = np.concatenate([data.soft_lo, np.full(ns, -np.inf)])
        h_u = np.concatenate([np.full(ns, np.inf), data.soft_hi])
        return c, h_l, h_u

    def solve(self, data: QpData, backend: str | None = None) -> QpResult:
        backend = backend or self.options.backend
        if backend not in BACKENDS:
            raise ValueError(f"LMPC backend must be one of {BACKENDS}, got {backend!r}")
        return self._solve_piqp(data) if backend == "piqp" else self._solve_cvxpy(data)

    def _solve_piqp(self, data: QpData) -> QpResult:
        """One PIQP solve on the solver kept from the last one: its data are replaced by `update` (P and G only
        when g_track or g_soft changed), which saves the solver's construction; the solution is a fresh setup's
        to round-off (PIQP starts every solve from its own initial point, and re-runs its preconditioner)."""
        c, h_l, h_u = self._vectors(data)
        solver = self._piqp
        if solver is None:
            p, g = self._matrices(data)
            solver = piqp.DenseSolver()
            s = solver.settings
            o = self.options
            s.eps_abs, s.eps_rel, s.max_iter, s.num_threads = o.qp_eps_abs, o.qp_eps_rel, o.qp_max_iter, 1
            solver.setup(p, c, G=g, h_l=h_l, h_u=h_u, x_l=self._x_l, x_u=self._x_u)
        elif np.array_equal(data.g_track, self._g_track) and np.array_equal(data.g_soft, self._g_soft):
            solver.update(c=c, h_l=h_l, h_u=h_u)
        else:
            p, g = self._matrices(data)
            solver.update(P=p, c=c, G=g, h_l=h_l, h_u=h_u)
        status = solver.solve()
        ok = status == piqp.PIQP_SOLVED
        z = np.array(solver.result.x)
        ok = ok and bool(np.all(np.isfinite(z)))
        # After a failure the next QP starts from a new solver: nothing of a failed solve can carry over.
        self._piqp = solver if ok else None
        self._g_track, self._g_soft = data.g_track.copy(), data.g_soft.copy()
        return QpResult(v=z[: self.structure.n_v], status=str(status).split(".")[-1], ok=ok,
                        iterations=int(solver.result.info.iter))

    def cvxpy_problem(self) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        """The DPP-parametrised cvxpy form of the same QP (built once, on first use)."""
        if self._cvx is None:
            self._cvx = self._build_cvxpy()
        return self._cvx

    def _build_cvxpy(self) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        o, st = self.options, self.structure
        nv, ns, ny = st.n_v, st.n_s, o.horizon * N_OUTPUTS
        par = {
            "g_track": cp.Parameter((ny, nv), name="g_track"),
            "f_track": cp.Parameter(ny, name="f_track"),
            "g_soft": cp.Parameter((ns, nv), name="g_soft"),
            "soft_lo": cp.Parameter(ns, name="soft_lo"),
            "soft_hi": cp.Parameter(ns, name="soft_hi"),
            "v_prev": cp.Parameter(N_INPUTS, name="v_prev"),
            "v_target": cp.Parameter(nv, name="v_target"),
        }
        v = cp.Variable(nv, name="v")
        s = cp.Variable(ns, name="s")
        wm = st.w_move[:, None] * st.move
        moves = wm @ v - cp.multiply(st.w_move, st.move_first @ par["v_prev"])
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
            v >= st.v_lower,
            v <= st.v_upper,
            s >= 0,
        ]
        return cp.Problem(cp.Minimize(objective), constraints), par, v

    def _solve_cvxpy(self, data: QpData) -> QpResult:
        problem, par, v = self.cvxpy_problem()
        for name, p in par.items():
            p.value = getattr(data, name)
        n_v = self.structure.n_v
        try:
            problem.solve(solver=cp.PIQP, eps_abs=self.options.qp_eps_abs, eps_rel=self.options.qp_eps_rel,
                          max_iter=self.options.qp_max_iter)
        except cp.error.SolverError as err:
            return QpResult(v=np.full(n_v, np.nan), status=f"solver_error: {err}", ok=False, iterations=0)
        value = v.value
        ok = problem.status == cp.OPTIMAL and value is not None and bool(np.all(np.isfinite(value)))
        stats = problem.solver_stats
        iters = stats.num_iters if stats is not None and stats.num_iters else 0
        return QpResult(v=np.asarray(value) if value is not None else np.full(n_v, np.nan),
                        status=str(problem.status), ok=ok, iterations=int(iters))
