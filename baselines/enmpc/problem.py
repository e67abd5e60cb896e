"""Solving the eNMPC's NLP with Ipopt: cold, primed (from an implicit-Euler solve) or warm (shifted solution)."""

from __future__ import annotations

import time
from dataclasses import replace
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from baselines.enmpc.nlp import CollocationNlp, valuation_coefficients
from baselines.enmpc.options import EnmpcOptions
from baselines.enmpc.process import apply_process_settings
from baselines.enmpc.solution import ACCEPTED_STATUSES, EnmpcSolution, WarmStart
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.episode import STOP_REQUESTED, inventory_rates
from benchmark.plant import PlantParameters, plant_functions, target_calculator
from benchmark.units import CONTROL_INTERVAL_S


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


class EnmpcProblem(CollocationNlp):
    """The economic NLP over ``n_intervals`` control intervals, built once and solved for any (x0, prices).

    ``solve(x0, z0, prices, u_prev, warm_start)``: x0 is the differential state at the start, z0 the algebraic
    state (initial guess only), u_prev the inputs applied before (reference of the first move penalty). The
    horizon's end is the day end: the terminal conditions (``EnmpcOptions``) hold there.
    """

    def __init__(self, params: PlantParameters, options: EnmpcOptions, n_intervals: int,
                 dt_s: float = CONTROL_INTERVAL_S) -> None:
        apply_process_settings(options)
        super().__init__(params, options, n_intervals, dt_s)
        self._solvers: dict[str, ca.Function] = {}
        self._stop: StopOnRequest | None = None
        self._newton: ca.Function | None = None
        self._solver("cold")
        self.build_time_s = time.perf_counter() - self._build_started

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
        if kind != "warm":
            # MUMPS's scaling and permutation off: each factorisation of a full day's KKT system ≈25 % cheaper
            # (measured: 0.36-0.41 s against 0.48-0.54 s per iteration), the iterations unchanged.
            ipopt.update(mumps_scaling=0, mumps_permuting_scaling=0)
        if kind == "primed":
            # From the coarse optimum simulated on the collocation grid (`simulated_guess`): a smaller barrier than
            # from the steady state (measured: 20 and 29 iterations on two default days; 63 on the first from the
            # interpolated optimum). 1e-5 rather than 1e-4: 794 -> 526 iterations over the 26 default and
            # validation days, adjusted costs within 3.3e-6 (docs/findings.md, "Speed"). Not Ipopt's adaptive
            # barrier: it ignores mu_init and starts at mu = 1 (measured: 14 iterations on the first day, but more
            # than 200 s of solving on the second).
            ipopt.update(mu_init=1e-5)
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


    def initial_guess(self, x0: np.ndarray, z0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Constant trajectory at (x0, z0, u0): the steady state when x0 is one."""
        u_s = (np.clip(u0, self.u_lo, self.u_hi) - self.u_lo) / (self.u_hi - self.u_lo)
        blk = np.concatenate([u_s, np.tile(x0 / self.x_scale, self.m), np.tile(z0 / self.z_scale, self.m)])
        return np.append(np.tile(blk, self.n), np.zeros(self.n_global))

    def solve(self, x0, z0, prices, u_prev=None, warm_start: WarmStart | None = None,
              demand_mol_s: float | None = None, target_tank_mol: float = TERMINAL_TANK_MOL,
              target_sump_mol: float | None = None, inventory_price: float | None = None) -> EnmpcSolution:
        """Solve from x0 to the end of the horizon (the day end).

        ``target_sump_mol`` is the sump holdup at the start of the day, the terminal sump target (unused when
        ``terminal_sump`` is "free"). None takes it from x0, i.e. treats this solve as starting the day; a re-solve
        later in the day must pass the day-start value, or the sump's day balance restarts at every solve.
        ``inventory_price`` [currency/MWh] values the end-of-day deviations from the targets with the terminal
        "valued" (the scorer's price statistic of the whole day); None takes the mean of ``prices``.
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
        price = float(np.mean(prices)) if inventory_price is None else float(inventory_price)
        if not np.isfinite(price):
            raise ValueError(f"inventory_price must be finite, got {inventory_price}")
        valuation = valuation_coefficients(inventory_rates(self.params, demand, target_tank_mol), price)
        weight = self.options.objective_scale / max(float(np.mean(np.abs(prices))), 1.0)
        u_prev_s = (u_prev - self.u_lo) / (self.u_hi - self.u_lo)
        p = np.concatenate([x0 / self.x_scale, prices, u_prev_s, [demand, target_tank_mol, sump_target, weight],
                            valuation])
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
            if self.options.initialisation in ("rule", "coarse") and self.options.points > 1:
                coarse_problem = self._coarse()
                start = None
                if self.options.initialisation == "rule":
                    start = coarse_problem.rule_start(x0, z0, prices, demand)
                coarse = coarse_problem.solve(x0, z0, prices, u_prev, start, demand, target_tank_mol, sump_target,
                                              price)
                if coarse.success:
                    # The same problem: its terminal slacks (the end-of-day deviations) carry over as they are.
                    slacks = coarse.warm_start.w[coarse_problem.n * coarse_problem.w_block :]
                    interpolated = self.guess_from_trajectory(coarse.states, coarse.algebraics, coarse.inputs, slacks)
                    args["x0"] = self.simulated_guess(x0, interpolated, demand)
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
        sol = self._solution(res, solver.stats(), time.perf_counter() - started, x0, prices, demand, p, weight)
        if kind == "primed" and not sol.success:
            # The coarse guess led Ipopt astray: the steady state is the guess that always starts feasible.
            solver = self._solver("cold")
            args["x0"], guess = self.initial_guess(x0, z0, u_prev), "steady"
            res = solver(**args)
            sol = self._solution(res, solver.stats(), time.perf_counter() - started, x0, prices, demand, p, weight)
        if coarse is None:
            return replace(sol, initial_guess=guess)
        return replace(sol, initial_guess=guess, coarse_iterations=coarse.iterations,
                       ipopt_time_s=sol.ipopt_time_s + coarse.ipopt_time_s)

    def _coarse(self) -> EnmpcProblem:
        coarse = replace(self.options, degree=1, elements_per_interval=1, initialisation="steady")
        return enmpc_problem(self.params, coarse, self.n)

    def rule_start(self, x0: np.ndarray, z0: np.ndarray, prices: np.ndarray, demand_mol_s: float) -> WarmStart:
        """A primal point from the price-rank rule's schedule on ``prices`` (`baselines.rule`): each interval at
        the economic steady-state inputs of its setpoint, the states this problem's own model gives from x0."""
        # Imported when a cold start needs it: the rule's module loads the LMPC package (cvxpy, PIQP).
        from baselines.rule import RuleOptions, rule_setpoints

        calculator = target_calculator(self.params, demand_mol_s)
        setpoints = rule_setpoints(self.params, prices, demand_mol_s, RuleOptions())
        inputs = np.array([calculator.inputs(s) for s in setpoints])
        constant = self.guess_from_trajectory(np.tile(x0, (self.n + 1, 1)), np.tile(z0, (self.n, 1)), inputs)
        return WarmStart(w=self.simulated_guess(x0, constant, demand_mol_s), lam_x=None, lam_g=None,
                         n_intervals=self.n, w_block=self.w_block, g_block=self.g_block)

    def guess_from_trajectory(self, states: np.ndarray, algebraics: np.ndarray, inputs: np.ndarray,
                              slacks: np.ndarray | None = None) -> np.ndarray:
        """Scaled point from a trajectory at the interval boundaries: states linear in time within each
        interval, algebraics held at their interval-end value, inputs as given; the global variables ``slacks``
        (zero if None)."""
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
        return np.append(np.concatenate(blocks), np.zeros(self.n_global) if slacks is None else slacks)

    def simulated_guess(self, x0: np.ndarray, w: np.ndarray, demand_mol_s: float) -> np.ndarray:
        """The point ``w`` with its states and algebraics replaced by the collocation model's own response to its
        inputs, interval after interval from x0 (Newton from w's values): the collocation equations then hold at the
        start. Interpolating the implicit-Euler optimum instead left them violated by up to 3e2 (scaled), and Ipopt
        spent 45 of its 60 iterations on a full day getting feasible in short steps. Where Newton fails, the rest
        of the day keeps w's values."""
        w = np.array(w, dtype=float)
        simulate = self._simulator()
        x_start = np.asarray(x0, dtype=float) / self.x_scale
        for k in range(self.n):
            block = w[k * self.w_block : (k + 1) * self.w_block]
            y = simulate(block[self.nu :], ca.vertcat(x_start, block[: self.nu], demand_mol_s))
            if not simulate.stats()["success"]:
                break
            block[self.nu :] = np.asarray(y).ravel()
            x_start = block[self._x_end_offset : self._x_end_offset + self.nx]
        return w

    def _simulator(self) -> ca.Function:
        """Newton on one interval's collocation equations: (states and algebraics, [x_start, u, demand]) -> root."""
        if self._newton is None:
            n_coll = self.m * (self.nx + self.nz)
            y = ca.SX.sym("y", n_coll)
            rest = ca.SX.sym("rest", self.nx + self.nu + 1)
            xs, u, dem = rest[: self.nx], rest[self.nx : self.nx + self.nu], rest[-1]
            residual = self._interval(xs, ca.vertcat(u, y), dem)[0][:n_coll]
            self._newton = ca.rootfinder("enmpc_simulate", "newton", ca.Function("g", [y, rest], [residual]),
                                         {"abstol": 1e-10, "max_iter": 30, "error_on_fail": False})
        return self._newton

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
