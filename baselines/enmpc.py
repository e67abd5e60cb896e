"""Economic NMPC on the full plant DAE: the perfect-information bound of the suite.

The plant's own CasADi functions (``plant_functions(params).dae`` / ``.outputs`` / ``.quadrature``) are discretised
by Radau collocation on the quarter-hour control grid (piecewise-constant inputs, one or more finite elements per
interval) and the economic NLP is solved by Ipopt (MUMPS, exact Hessian). In closed loop the horizon shrinks to
the end of the day and the problem is re-solved every ``resolve_every`` intervals, warm-started from the previous
solution shifted; between solves the stored plan is applied.

NLP layout. The decision vector is one block per control interval, ``[u (4), X (m·n_x), Z (m·n_z)]`` with
m = degree · elements collocation points, followed by the global variables (one slack per terminal condition when
they are soft: tank, then sump). The constraints are one block per interval, ``[collocation (m·(n_x + n_z)), path
outputs (m·n_out)]``, followed by the global ones. Shifting a solution by k intervals is therefore slicing off k blocks.
Variables are scaled by the nominal steady state (inputs to [0, 1] of their range), ODE residuals by the same state
scale, path outputs by their bound magnitude.

Path constraints (``benchmark.constraints.PATH_CONSTRAINTS``) hold at every collocation point; Radau's last point of
every element is its end, so every interval end is included. Bounds on plain states (tank, sump) are variable
bounds, the others (impurity, ΔT_IRC) nonlinear constraints.

Derivatives ("structured", the default): every interval is the same SX function of (x_start, block), so its
Jacobian and Lagrangian Hessian are generated once as small SX functions, mapped over the horizon and assembled
with a constant selection matrix. A full day builds in 0.2 s, where letting CasADi expand the whole NLP to SX and
differentiate it takes 11–15 s per horizon length, for about the same evaluation speed.

Terminal conditions (see ``EnmpcOptions``): the tank ends at ``TERMINAL_TANK_MOL`` and the column sump at its
day-start holdup. Both are integrators, so without a terminal condition the day's plan would store or spend their
contents unpaid (measured with a free sump on the first default day: it ended 2 530 mol above a nominal start of
10 000 mol, 1 970 mol below an economic start of 14 500 mol).

Cold solves start from an implicit-Euler solve of the same problem (see ``EnmpcOptions.initialisation``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.episode import STOP_REQUESTED, initial_state
from benchmark.plant import (
    CONTROL_INTERVAL_S,
    INPUT_NAMES,
    OUTPUT_NAMES,
    QUADRATURE_NAMES,
    PlantParameters,
    plant_functions,
    steady_state,
)
from benchmark.scenarios import Scenario

STEPS_PER_DAY = 96
J_PER_MWH = 3.6e9
ENERGY_NAMES = ("e_comp_j", "e_liq_j", "e_tur_j", "e_net_j")
# Ipopt statuses whose point is accepted as a plan.
ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
DERIVATIVE_MODES = ("structured", "expand", "mx")
INITIALISATIONS = ("coarse", "steady")
TERMINAL_MODES = ("hard", "soft")
TERMINAL_SUMP_MODES = ("start", "free")
# Plain states whose path bounds become variable bounds: output name -> layout attribute.
_STATE_OUTPUTS = {"n_tank_mol": "tank", "sump_holdup_mol": "sump"}
_SLACK_SCALE_MOL = 1e3  # the soft-terminal slack variables are in 1000 mol
_INT_OPTIONS = ("resolve_every", "degree", "elements_per_interval", "max_iter")


@dataclass(frozen=True)
class EnmpcOptions:
    """Options of the eNMPC; every default is stated with why.

    Terminal conditions, both at the end of the solved horizon. In closed loop that end is always the day end
    ``day_end`` (the horizon shrinks to it), so a short ``horizon`` is a short day that both conditions close; a
    horizon that stops before the day end never occurs there. Solving an ``EnmpcProblem`` directly, its end is
    taken as the day end.

    - Tank: ``n_tank_mol`` = ``TERMINAL_TANK_MOL`` (the seed's constraint).
    - Sump (``terminal_sump``): "start" (default) makes ``sump_holdup_mol`` equal its day-start value, the plant's
      state at step 0, which every re-solve of the shrinking horizon targets (not the holdup it starts from);
      "free" leaves it unconstrained (within its path bounds), the formulation before the condition existed.

    ``terminal`` treats both alike: "hard" (default) fixes the last interval-end state by equal variable bounds,
    "soft" adds an exact L1 penalty per condition (``terminal_weight`` per mol off target).
    """

    # Last interval (exclusive, counted from the start of the day) the shrinking horizon plans to; None = end of
    # day (96). A shorter value makes a short "day", e.g. for tests; the terminal constraint then applies there.
    horizon: int | None = None
    # Re-solve hourly: day-ahead prices are hourly, and a re-solve costs seconds.
    resolve_every: int = 4
    # Radau degree 3 (order 5) on one element per 900-s interval reproduces the plant's day energy to ≈1e-6 and
    # the impurity at interval ends to ≤0.3 ppm on a volatile day (≤6 ppm right after a 20 mol/s air step);
    # degree 2 solves twice as fast but misses the impurity by ≈8 ppm after that day's first move.
    degree: int = 3
    elements_per_interval: int = 1
    # Ipopt tolerance on the scaled problem; 1e-6 leaves the economics unchanged to ≈1e-7 relative.
    tol: float = 1e-6
    max_iter: int = 500
    # Terminal conditions (tank, and the sump unless terminal_sump is "free"): "hard" (equalities, the seed's
    # formulation of the tank's) or "soft" (exact L1 penalties). One switch for both: they are the same kind of
    # condition, a day balance on an integrator, and a soft one is exact anyway at the default weight.
    terminal: str = "hard"
    # Terminal sump holdup: "start" (its day-start value) or "free" (no condition). The sump is an integrator;
    # left free the plan ends the day ≈2 000-2 500 mol off its start (measured), liquid stored or spent unpaid.
    terminal_sump: str = "start"
    # Soft-terminal weight [currency per mol off target], tank and sump: ≈100× the largest marginal value of stored
    # product (≈36 kJ/mol at ≈1000 currency/MWh ≈ 0.01 currency/mol), so the penalty is exact when the target is
    # reachable. Sump liquid is worth as much (measured on the first default day: 7.8e-4 currency/mol, by central
    # differences of the day optimum in the sump target), and the soft optimum ends on both targets to 1e-9 mol.
    terminal_weight: float = 1.0
    # Input-move regularisation [currency per squared move in units of the input range]: breaks ties on days when
    # prices hardly differ and steadies Ipopt (measured on a negative-price day: 79 iterations instead of 123, the
    # day's cost higher by 0.012 currency, 0.01 % of its gross energy cost).
    move_weight: float = 0.01
    # The NLP objective is objective_scale · Σ (price_k / mean|price|) · E_k [MWh] + the same-scaled terms:
    # normalising by the mean price makes Ipopt's path independent of the price level; 1000 per MWh puts the
    # gradient in the scaled inputs at O(10) (measured on a full day: 46 iterations, 52 at 300).
    objective_scale: float = 1000.0
    # "structured": mapped per-interval SX derivatives (fast build, fast evaluation); "expand": CasADi expands the
    # NLP to SX and differentiates it (same evaluation speed, 10-15 s build); "mx": CasADi's MX derivatives
    # (fast build, 4x slower evaluation). Kept selectable so the speed comparison can be rerun.
    derivatives: str = "structured"
    # Warm-start Ipopt's multipliers from the shifted previous solution as well as its primal point.
    warm_start_duals: bool = True
    # Keep freed memory mapped (glibc mallopt, process-wide): MUMPS allocates its factor workspace anew on every
    # factorisation, and returning it to the kernel each time cost page faults (measured: 1.0 s of kernel time in
    # a 12.6-s cold solve, 38 s of 76 s on a loaded machine; 0.1 s with the heap kept).
    keep_heap: bool = True
    # Threads of the OpenBLAS bundled with CasADi, which runs MUMPS's dense kernels; None leaves its default (one
    # per core). One: with two threads on two busy cores they spin in the kernel (measured: a cold solve took
    # 105 s, 54 s of it kernel time, against 42 s single-threaded); on idle cores two threads gained only ≈10 %.
    solver_threads: int | None = 1
    # Cold-start guess: "coarse" solves the same problem on implicit Euler (degree 1, a third of the variables)
    # from the steady state and interpolates it onto the collocation grid; "steady" starts from the constant
    # steady state. Measured (full day, cold): 18.7 / 12.1 / 7.1 / 4.1 s against 43 / 27 / 10 / 4.7 s on a
    # negative-price, a negative, a volatile and a calm day: Ipopt's long non-convex approach to a load-shifting
    # optimum is then walked on the small problem.
    initialisation: str = "coarse"
    # Extra Ipopt options passed through unchanged (e.g. {"print_level": 5, "print_timing_statistics": "yes"}).
    ipopt_options: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.horizon is not None and not 1 <= self.horizon <= STEPS_PER_DAY:
            raise ValueError(f"horizon must be in 1..{STEPS_PER_DAY} intervals or None, got {self.horizon}")
        for name in _INT_OPTIONS:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.solver_threads is not None and self.solver_threads < 1:
            raise ValueError(f"solver_threads must be a positive integer or None, got {self.solver_threads}")
        if self.degree > 9:
            raise ValueError(f"degree must be at most 9 (Radau collocation), got {self.degree}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")
        if self.terminal not in TERMINAL_MODES:
            raise ValueError(f"terminal must be one of {TERMINAL_MODES}, got {self.terminal!r}")
        if self.terminal_sump not in TERMINAL_SUMP_MODES:
            raise ValueError(f"terminal_sump must be one of {TERMINAL_SUMP_MODES}, got {self.terminal_sump!r}")
        if self.terminal_weight < 0 or self.move_weight < 0:
            raise ValueError("terminal_weight and move_weight must be non-negative")
        if not self.objective_scale > 0:
            raise ValueError(f"objective_scale must be positive, got {self.objective_scale}")
        if self.derivatives not in DERIVATIVE_MODES:
            raise ValueError(f"derivatives must be one of {DERIVATIVE_MODES}, got {self.derivatives!r}")
        if self.initialisation not in INITIALISATIONS:
            raise ValueError(f"initialisation must be one of {INITIALISATIONS}, got {self.initialisation!r}")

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
            items = passthrough.items() if isinstance(passthrough, Mapping) else passthrough
            kwargs["ipopt_options"] = tuple(sorted((str(k), v) for k, v in items))
        for name in _INT_OPTIONS:
            if name in kwargs:
                kwargs[name] = int(kwargs[name])
        for name in ("horizon", "solver_threads"):
            if kwargs.get(name) is not None:
                kwargs[name] = int(kwargs[name])
        return cls(**kwargs)


@dataclass(frozen=True)
class WarmStart:
    """Primal (and optionally dual) point of the scaled NLP, with the block sizes needed to shift it."""

    w: np.ndarray
    lam_x: np.ndarray | None
    lam_g: np.ndarray | None
    n_intervals: int
    w_block: int
    g_block: int

    def shifted(self, k: int, with_duals: bool = True) -> WarmStart:
        """The point for the problem k intervals later: the first k interval blocks dropped."""
        if not 0 <= k < self.n_intervals:
            raise ValueError(f"cannot shift a {self.n_intervals}-interval solution by {k} intervals")
        keep_duals = with_duals and self.lam_x is not None and self.lam_g is not None
        return WarmStart(
            w=self.w[k * self.w_block :],
            lam_x=self.lam_x[k * self.w_block :] if keep_duals else None,
            lam_g=self.lam_g[k * self.g_block :] if keep_duals else None,
            n_intervals=self.n_intervals - k,
            w_block=self.w_block,
            g_block=self.g_block,
        )


@dataclass(frozen=True)
class EnmpcSolution:
    """One open-loop solve. Arrays are per control interval; states include the initial state (n + 1 rows)."""

    inputs: np.ndarray  # (n, 4), ordered as INPUT_NAMES
    states: np.ndarray  # (n + 1, n_x) at the interval boundaries
    algebraics: np.ndarray  # (n, n_z) at the interval ends
    outputs: np.ndarray  # (n, len(OUTPUT_NAMES)) at the interval ends
    energies_j: np.ndarray  # (n, 4) ordered as ENERGY_NAMES, by the collocation quadrature
    prices: np.ndarray  # (n,)
    predicted_cost: float  # Σ price · E_net [currency], without regularisation or penalty
    objective: float  # the NLP objective in currency (cost + regularisation + penalty)
    status: str
    iterations: int
    solve_time_s: float  # wall time of solve(), including the coarse pre-solve of a cold start
    ipopt_time_s: float  # Ipopt's own wall clock (solver.stats()["t_wall_total"]), coarse pre-solve included
    success: bool
    warm_start: WarmStart = field(repr=False)
    initial_guess: str = "steady"  # "warm" (given point), "coarse" (implicit-Euler solve) or "steady"
    coarse_iterations: int = 0  # Ipopt iterations of the coarse solve (included in solve_time_s, not iterations)

    @property
    def n_intervals(self) -> int:
        return len(self.inputs)

    def output(self, name: str) -> np.ndarray:
        return self.outputs[:, OUTPUT_NAMES.index(name)]


def _lagrange(nodes: np.ndarray, r: int) -> np.poly1d:
    poly = np.poly1d([1.0])
    for s, node in enumerate(nodes):
        if s != r:
            poly *= np.poly1d([1.0, -node]) / (nodes[r] - node)
    return poly


def _collocation(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radau IIA: C[r, j] = dℓ_r/dτ at τ_j for the state basis on τ0 = 0 and the d points, D[r] = ℓ_r(1), and the
    Radau quadrature weights B[j] = ∫ℓ̃_j of the basis on the d points alone (exact to degree 2d - 2)."""
    points = np.array(ca.collocation_points(degree, "radau"))
    tau = np.append(0.0, points)
    basis = [_lagrange(tau, r) for r in range(degree + 1)]
    c = np.array([[np.polyder(ell)(t) for t in points] for ell in basis])
    d = np.array([ell(1.0) for ell in basis])
    b = np.array([np.polyint(_lagrange(points, j))(1.0) for j in range(degree)])
    return c, d, b


@cache
def _keep_heap_mapped() -> bool:
    """Serve large allocations from the heap and never trim it (glibc only; elsewhere a no-op)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    limit = 2**31 - 1
    return bool(mallopt(m_mmap_threshold, limit)) and bool(mallopt(m_trim_threshold, limit))


def _set_solver_blas_threads(threads: int) -> bool:
    """Set the thread count of CasADi's bundled OpenBLAS (a no-op where the library is not found)."""
    candidates = sorted(Path(ca.__file__).parent.glob("libcasadi-tp-openblas.so*"))
    if not candidates:
        return False
    try:
        lib = ctypes.CDLL(str(candidates[0]))
        lib.openblas_set_num_threads(int(threads))
        return int(lib.openblas_get_num_threads()) == threads
    except (OSError, AttributeError):
        return False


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



class StopOnRequest(ca.Callback):
    """Ipopt's iteration callback: asks Ipopt to stop (returns 1) once a stop of the run was requested, so Ctrl-C
    or a kill ends a full-day solve within one iteration instead of after it (Ipopt otherwise swallows the
    interrupt and solves on for up to a minute)."""

    def __init__(self, name: str, n_x: int, n_g: int) -> None:
        ca.Callback.__init__(self)
        self.n_x, self.n_g = n_x, n_g
        self.construct(name, {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n_x)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.n_g)
        return ca.Sparsity(0, 0)

    def eval(self, arg: list) -> list:
        return [1 if STOP_REQUESTED.is_set() else 0]


class EnmpcProblem:
    """The economic NLP over ``n_intervals`` control intervals, built once and solved for any (x0, prices).

    ``solve(x0, z0, prices, u_prev, warm_start)``: x0 is the differential state at the start, z0 the algebraic
    state (initial guess only), u_prev the inputs applied before (reference of the first move penalty). The
    horizon's end is the day end: the terminal conditions (``EnmpcOptions``) hold there.
    """

    def __init__(self, params: PlantParameters, options: EnmpcOptions, n_intervals: int,
                 dt_s: float = CONTROL_INTERVAL_S) -> None:
        if n_intervals < 1:
            raise ValueError(f"n_intervals must be at least 1, got {n_intervals}")
        self.params, self.options, self.n, self.dt_s = params, options, int(n_intervals), float(dt_s)
        if options.keep_heap:
            _keep_heap_mapped()
        if options.solver_threads is not None:
            _set_solver_blas_threads(options.solver_threads)
        fn = plant_functions(params)
        self.layout = fn.layout
        self.nx, self.nz, self.nu, self.m = fn.layout.n_x, fn.layout.n_z, len(INPUT_NAMES), options.points
        self.w_block = self.nu + self.m * (self.nx + self.nz)
        self.x_scale, self.z_scale = _scales(params)
        self.u_lo, self.u_hi = params.bounds.as_arrays()
        self.path_rows, self.state_bounds = _path_rows()
        # Terminal conditions in the order of their slacks: the tank always, the sump unless it is free.
        self.terminal_states = ("tank",) + (("sump",) if options.terminal_sump == "start" else ())
        self.n_global = len(self.terminal_states) if options.terminal == "soft" else 0
        self._x_end_offset = self.nu + (self.m - 1) * self.nx  # Radau: the last point is the interval end
        started = time.perf_counter()
        self._interval = self._interval_function(fn)
        self.g_block = self._interval.size1_out(0)
        self._nlp, self._derivatives = self._formulate()
        self._solvers: dict[str, ca.Function] = {}
        self._stop: StopOnRequest | None = None
        self._solver("cold")
        self._bounds = self._static_bounds()
        self.build_time_s = time.perf_counter() - started

    @property
    def n_w(self) -> int:
        return self.n * self.w_block + self.n_global

    def end_index(self, attr: str) -> int:
        """Index in w of the state ``layout.<attr>`` at the end of the horizon."""
        return (self.n - 1) * self.w_block + self._x_end_offset + getattr(self.layout, attr)

    @property
    def tank_end_index(self) -> int:
        """Index in w of the tank state at the end of the horizon."""
        return self.end_index("tank")

    @property
    def sump_end_index(self) -> int:
        """Index in w of the sump holdup at the end of the horizon."""
        return self.end_index("sump")

    # ----------------------------------------------------------------------------------------- construction

    def _interval_function(self, fn) -> ca.Function:
        """One control interval in scaled variables: (x_start, block, demand) -> (residuals, x_end, energies)."""
        o, nx, nz, nu = self.options, self.nx, self.nz, self.nu
        c, d_end, b = _collocation(o.degree)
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
        # [mol], weight. The targets are parameters so one NLP serves every day and every re-solve.
        p = ca.MX.sym("p", nx + n + nu + 4)
        x0, prices, u_prev = p[:nx], p[nx : nx + n], p[nx + n : nx + n + nu]
        demand, weight = p[nx + n + nu], p[nx + n + nu + 3]
        targets = {"tank": p[nx + n + nu + 1], "sump": p[nx + n + nu + 2]}
        blocks = ca.reshape(w[: n * bw], bw, n)
        x_ends = blocks[self._x_end_offset : self._x_end_offset + nx, :]
        starts = ca.horzcat(x0, x_ends[:, : n - 1])  # x_start of interval k is x_end of interval k - 1
        residual, _, energy = self._interval.map(n)(starts, blocks, demand)
        coef = weight * prices / J_PER_MWH  # objective weight of each interval's net energy [1/J]
        f_energy = ca.dot(coef, energy[3, :].T)
        moves = ca.horzcat(u_prev, blocks[:nu, :])
        f_rest = weight * o.move_weight * ca.sumsqr(moves[:, 1:] - moves[:, :-1])
        g_rest = []
        if o.terminal == "soft":
            # slack_i >= |end_i - target_i| by two inequalities; its weight in the objective makes the penalty L1.
            for i, attr in enumerate(self.terminal_states):
                idx = getattr(self.layout, attr)
                end = x_ends[idx, n - 1] * self.x_scale[idx]
                slack = w[n * bw + i]
                f_rest += weight * o.terminal_weight * _SLACK_SCALE_MOL * slack
                g_rest += [(end - targets[attr]) / _SLACK_SCALE_MOL + slack,
                           (targets[attr] - end) / _SLACK_SCALE_MOL + slack]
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

    @property
    def _stop_callback(self) -> StopOnRequest:
        if self._stop is None:
            self._stop = StopOnRequest("enmpc_stop", self._nlp["x"].numel(), self._nlp["g"].numel())
        return self._stop

    def _solver(self, kind: str) -> ca.Function:
        """Ipopt on the NLP, by initialisation: "cold" (steady state), "primed" (interpolated coarse optimum) and
        "warm" (shifted primal-dual point) share the NLP and its derivative functions; only Ipopt's options differ."""
        if kind in self._solvers:
            return self._solvers[kind]
        o = self.options
        ipopt = {
            "tol": o.tol,
            "max_iter": o.max_iter,
            "print_level": 0,
            "sb": "yes",
            "linear_solver": "mumps",
            "hessian_approximation": "exact",
            # The cold start is a steady state, hence feasible: a small initial barrier keeps Ipopt from first
            # pushing every input to the middle of its box (measured on a full day: 51 iterations, 162 with
            # Ipopt's default 0.1).
            "mu_init": 1e-3,
        }
        if kind == "primed":
            # From the interpolated coarse optimum: a smaller barrier than from the steady state (measured: 24-34
            # iterations at 1e-4, 22-49 at 1e-3).
            ipopt.update(mu_init=1e-4)
        if kind == "warm":
            # Start from the shifted primal-dual point with the barrier where it ended. MUMPS's own scaling is off:
            # with near-active bounds it made each factorisation ≈8x slower (measured: 15 s vs 1.8 s, 6 iterations).
            # Bound pushes of 1e-6, not 1e-9: the last hour of a day that refills the sump to its start value sits
            # on several input bounds, and from points that close to them Ipopt's warm start failed in restoration
            # (measured on the negative-price day: 28 iterations then a 27-iteration cold retry; 3 iterations at
            # 1e-6). On four days the warm re-solves then took 98-159 iterations in all instead of 122-175, at
            # unchanged cost.
            ipopt.update(warm_start_init_point="yes", warm_start_bound_push=1e-6, warm_start_mult_bound_push=1e-6,
                         warm_start_slack_bound_push=1e-6, mu_init=1e-6, mumps_scaling=0)
        ipopt.update(dict(o.ipopt_options))
        opts: dict[str, Any] = {"print_time": False, "record_time": True, "ipopt": ipopt, **self._derivatives,
                                "iteration_callback": self._stop_callback}
        if o.derivatives == "expand":
            opts["expand"] = True
        self._solvers[kind] = ca.nlpsol(f"enmpc_{kind}", "ipopt", self._nlp, opts)
        return self._solvers[kind]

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
        ubx = np.append(np.tile(ubx_blk, n), np.full(self.n_global, np.inf))
        n_coll = m * (self.nx + self.nz)
        path_lo = np.tile([lo / s for _, lo, _, s in self.path_rows], m)
        path_hi = np.tile([hi / s for _, _, hi, s in self.path_rows], m)
        lbg_blk = np.concatenate([np.zeros(n_coll), path_lo])
        ubg_blk = np.concatenate([np.zeros(n_coll), path_hi])
        n_rest = 2 * self.n_global
        lbg = np.append(np.tile(lbg_blk, n), np.zeros(n_rest))
        ubg = np.append(np.tile(ubg_blk, n), np.full(n_rest, np.inf))
        return lbx, ubx, lbg, ubg

    # ------------------------------------------------------------------------------------------------ solve

    def initial_guess(self, x0: np.ndarray, z0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Constant trajectory at (x0, z0, u0): the steady state when x0 is one."""
        u_s = (np.clip(u0, self.u_lo, self.u_hi) - self.u_lo) / (self.u_hi - self.u_lo)
        blk = np.concatenate([u_s, np.tile(x0 / self.x_scale, self.m), np.tile(z0 / self.z_scale, self.m)])
        return np.append(np.tile(blk, self.n), np.zeros(self.n_global))

    def solve(self, x0, z0, prices, u_prev=None, warm_start: WarmStart | None = None,
              demand_mol_s: float | None = None, target_tank_mol: float = TERMINAL_TANK_MOL,
              target_sump_mol: float | None = None) -> EnmpcSolution:
        """Solve from x0 to the end of the horizon (the day end).

        ``target_sump_mol`` is the sump holdup at the start of the day, the terminal sump target (unused when
        ``terminal_sump`` is "free"). None takes it from x0, i.e. treats this solve as starting the day; a re-solve
        later in the day must pass the day-start value, or the sump's day balance restarts at every solve.
        """
        x0 = np.asarray(x0, dtype=float).ravel()
        z0 = np.asarray(z0, dtype=float).ravel()
        prices = np.asarray(prices, dtype=float).ravel()
        if x0.shape != (self.nx,) or z0.shape != (self.nz,):
            raise ValueError(f"x0 and z0 must have {self.nx} and {self.nz} entries, got {x0.size} and {z0.size}")
        if prices.shape != (self.n,) or not np.all(np.isfinite(prices)):
            raise ValueError(f"prices must be {self.n} finite values for this horizon, got {prices.size} values")
        demand = self.params.demand_mol_s if demand_mol_s is None else float(demand_mol_s)
        u_prev = (self.u_lo + self.u_hi) / 2 if u_prev is None else np.asarray(u_prev, dtype=float).ravel()
        sump_target = float(x0[self.layout.sump] if target_sump_mol is None else target_sump_mol)
        if not np.isfinite(sump_target):
            raise ValueError(f"target_sump_mol must be finite, got {target_sump_mol}")
        weight = self.options.objective_scale / max(float(np.mean(np.abs(prices))), 1.0)
        u_prev_s = (u_prev - self.u_lo) / (self.u_hi - self.u_lo)
        p = np.concatenate([x0 / self.x_scale, prices, u_prev_s, [demand, target_tank_mol, sump_target, weight]])
        lbx, ubx, lbg, ubg = self._bounds
        if self.options.terminal == "hard":
            # Equal bounds fix the last interval-end state: Ipopt takes a fixed variable out of its iteration, so
            # the equality holds exactly at every iterate, not just to the constraint tolerance.
            lbx, ubx = lbx.copy(), ubx.copy()
            targets = {"tank": target_tank_mol, "sump": sump_target}
            for attr in self.terminal_states:
                idx = self.end_index(attr)
                lbx[idx] = ubx[idx] = targets[attr] / self.x_scale[getattr(self.layout, attr)]
        args = {"p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        kind, guess, coarse = "cold", "steady", None
        started = time.perf_counter()
        if warm_start is None:
            args["x0"] = self.initial_guess(x0, z0, u_prev)
            if self.options.initialisation == "coarse" and self.options.points > 1:
                coarse = self._coarse().solve(x0, z0, prices, u_prev, None, demand, target_tank_mol, sump_target)
                if coarse.success:
                    args["x0"] = self.guess_from_trajectory(coarse.states, coarse.algebraics, coarse.inputs)
                    kind, guess = "primed", "coarse"
        else:
            if warm_start.w.size != self.n_w:
                raise ValueError(f"warm start has {warm_start.w.size} variables, this problem {self.n_w}")
            args["x0"] = warm_start.w
            guess = "warm"
            if warm_start.lam_x is not None and warm_start.lam_g is not None:
                args["lam_x0"], args["lam_g0"], kind = warm_start.lam_x, warm_start.lam_g, "warm"
        solver = self._solver(kind)
        res = solver(**args)
        elapsed = time.perf_counter() - started
        sol = self._solution(res, solver.stats(), elapsed, x0, prices, demand, p, weight)
        if coarse is None:
            return replace(sol, initial_guess=guess)
        return replace(sol, initial_guess=guess, coarse_iterations=coarse.iterations,
                       ipopt_time_s=sol.ipopt_time_s + coarse.ipopt_time_s)

    def _coarse(self) -> EnmpcProblem:
        coarse = replace(self.options, degree=1, elements_per_interval=1, initialisation="steady")
        return enmpc_problem(self.params, coarse, self.n)

    def guess_from_trajectory(self, states: np.ndarray, algebraics: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Scaled point from a trajectory at the interval boundaries: states linear in time within each
        interval, algebraics held at their interval-end value, inputs as given."""
        o = self.options
        # Normalised time of every collocation point within its interval.
        tau = np.concatenate([(e + np.array(ca.collocation_points(o.degree, "radau"))) / o.elements_per_interval
                              for e in range(o.elements_per_interval)])
        u_s = (np.clip(inputs, self.u_lo, self.u_hi) - self.u_lo) / (self.u_hi - self.u_lo)
        blocks = []
        for k in range(self.n):
            xs = states[k] + np.outer(tau, states[k + 1] - states[k])
            zs = np.tile(algebraics[k], (self.m, 1))
            blocks.append(np.concatenate([u_s[k], (xs / self.x_scale).ravel(), (zs / self.z_scale).ravel()]))
        return np.append(np.concatenate(blocks), np.zeros(self.n_global))

    def _solution(self, res, stats, elapsed, x0, prices, demand, p, weight) -> EnmpcSolution:
        n, nu, nx, nz, m = self.n, self.nu, self.nx, self.nz, self.m
        w = np.asarray(res["x"]).ravel()
        blocks = w[: n * self.w_block].reshape(n, self.w_block)
        # Ipopt may end a hair outside a bound (bound_relax_factor); the plant rejects that, so clip.
        inputs = np.clip(self.u_lo + (self.u_hi - self.u_lo) * blocks[:, :nu], self.u_lo, self.u_hi)
        x_end = blocks[:, self._x_end_offset : self._x_end_offset + nx] * self.x_scale
        z_end = blocks[:, nu + m * nx + (m - 1) * nz :] * self.z_scale
        fn = plant_functions(self.params)
        outputs = np.array([np.asarray(fn.outputs(x_end[k], z_end[k], inputs[k], demand)).ravel()
                            for k in range(n)])
        cost, energy = self._cost_fn(w, p)
        status = str(stats.get("return_status", "unknown"))
        return EnmpcSolution(
            inputs=inputs,
            states=np.vstack([x0, x_end]),
            algebraics=z_end,
            outputs=outputs,
            energies_j=np.asarray(energy).T,
            prices=prices,
            predicted_cost=float(cost),
            objective=float(res["f"]) / weight,
            status=status,
            iterations=int(stats.get("iter_count", -1)),
            solve_time_s=elapsed,
            ipopt_time_s=float(stats.get("t_wall_total", elapsed)),
            success=bool(stats.get("success", False)) and status in ACCEPTED_STATUSES,
            warm_start=WarmStart(w=w, lam_x=np.asarray(res["lam_x"]).ravel(), lam_g=np.asarray(res["lam_g"]).ravel(),
                                 n_intervals=n, w_block=self.w_block, g_block=self.g_block),
        )


@cache
def enmpc_problem(params: PlantParameters, options: EnmpcOptions, n_intervals: int) -> EnmpcProblem:
    """Problem cached per (params, options, n): the shrinking horizon reuses each length across days."""
    return EnmpcProblem(params, options, n_intervals)


@dataclass(frozen=True)
class SolveRecord:
    """Health of one closed-loop solve."""

    step: int
    horizon: int
    status: str
    success: bool
    iterations: int  # Ipopt iterations on the collocation NLP
    coarse_iterations: int  # and on the implicit-Euler pre-solve of a cold start
    solve_time_s: float
    ipopt_time_s: float
    predicted_cost: float
    warm: bool  # the first attempt started from the shifted previous solution
    attempts: int  # 2 when a failed warm start was retried cold


class EnmpcController:
    """Shrinking-horizon eNMPC: re-solves every ``resolve_every`` intervals and applies the plan in between.

    A solve that does not converge falls back to the previous feasible plan (the nominal steady state when there is
    none), is flagged ``solver_failed`` and is retried at the next interval; a warm-started solve that fails is
    first retried once from the cold initial guess.
    """

    name = "enmpc"

    def __init__(self, config: ControllerConfig) -> None:
        self.params = config.params
        self.options = EnmpcOptions.from_mapping(config.options)
        self.history: list[SolveRecord] = []
        self._plan: EnmpcSolution | None = None
        self._plan_start = 0
        self._retry = False
        self._demand = self.params.demand_mol_s
        self._fallback: np.ndarray | None = None
        self._sump_index = plant_functions(self.params).layout.sump
        self._sump_start: float | None = None  # the day-start sump holdup, the terminal sump target

    def reset(self, scenario: Scenario) -> None:
        self._demand = scenario.demand_mol_s
        _, self._fallback = initial_state(self.params, scenario)
        self.history = []
        self._plan = None
        self._plan_start = 0
        self._retry = False
        # Recorded from the first observation of the day (step 0 of the episode): the plant's own state, so the
        # target is the day-start holdup whatever initial state the episode chose.
        self._sump_start = None

    def problem(self, n_intervals: int) -> EnmpcProblem:
        return enmpc_problem(self.params, self.options, n_intervals)

    def act(self, observation: Observation) -> Action:
        if self._fallback is None:
            raise RuntimeError("EnmpcController.act called before reset")
        k = observation.step
        if self._sump_start is None:
            self._sump_start = float(np.asarray(observation.state.x, dtype=float)[self._sump_index])
        remaining = self.options.day_end - k
        if remaining <= 0:
            # Past the end of the planning horizon (a short test day): hold the last applied input.
            return Action(inputs=np.asarray(observation.previous_inputs, dtype=float), solver_status="beyond_horizon",
                          solved=False, stats={"resolved": 0.0})
        if self._plan is None or self._retry or k % self.options.resolve_every == 0:
            return self._resolve(observation, remaining)
        offset = k - self._plan_start
        return Action(inputs=self._plan.inputs[offset].copy(), solver_status="plan", solved=False,
                      stats={"resolved": 0.0, "plan_offset": float(offset)})

    def _resolve(self, observation: Observation, remaining: int) -> Action:
        k, o = observation.step, self.options
        problem = self.problem(remaining)
        prices = np.asarray(observation.forecast, dtype=float)[:remaining]
        warm = None
        if self._plan is not None:
            warm = self._plan.warm_start.shifted(k - self._plan_start, o.warm_start_duals)
        attempts = [warm, None] if warm is not None else [None]
        iterations, coarse_iterations, elapsed, ipopt_time = 0, 0, 0.0, 0.0
        sol, status, tried = None, "not_solved", 0
        for guess in attempts:
            tried += 1
            try:
                # Every re-solve targets the day-start sump holdup, so the day as a whole balances the sump.
                sol = problem.solve(observation.state.x, observation.state.z, prices, observation.previous_inputs,
                                    warm_start=guess, demand_mol_s=self._demand, target_sump_mol=self._sump_start)
            except RuntimeError as err:  # a CasADi evaluation error: treated like a failed solve
                sol, status = None, f"Error: {str(err).splitlines()[-1]}"
                continue
            iterations += sol.iterations
            coarse_iterations += sol.coarse_iterations
            elapsed += sol.solve_time_s
            ipopt_time += sol.ipopt_time_s
            status = sol.status
            if sol.success:
                break
        success = sol is not None and sol.success
        predicted = sol.predicted_cost if sol is not None else float("nan")
        self.history.append(SolveRecord(k, remaining, status, success, iterations, coarse_iterations, elapsed,
                                        ipopt_time, predicted, warm is not None, tried))
        stats = {"resolved": 1.0, "ipopt_iterations": float(iterations + coarse_iterations), "ipopt_time_s": ipopt_time,
                 "predicted_cost": predicted, "horizon_intervals": float(remaining)}
        if success:
            assert sol is not None
            self._plan, self._plan_start, self._retry = sol, k, False
            return Action(inputs=sol.inputs[0].copy(), solver_status=status, stats=stats)
        self._retry = True
        if self._plan is not None:
            inputs = self._plan.inputs[k - self._plan_start].copy()
        else:
            inputs = np.asarray(self._fallback, dtype=float).copy()
        return Action(inputs=inputs, solver_status=status, solver_failed=True, stats=stats)
