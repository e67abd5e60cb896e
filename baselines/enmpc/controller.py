"""The eNMPC as a suite controller (registered name "enmpc"): shrinking horizon, re-solves, fall-backs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.enmpc.options import EnmpcOptions
from baselines.enmpc.problem import EnmpcProblem, enmpc_problem
from baselines.enmpc.solution import EnmpcSolution
from benchmark.constraints import PATH_CONSTRAINTS, PathConstraint
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.episode import initial_state
from benchmark.metrics import VIOLATION_TIME_TOLERANCE, inventory_price
from benchmark.plant import plant_functions
from benchmark.scenarios import Scenario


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
    reason: str = "scheduled"  # "first", "scheduled" (periodic), "drift" or "retry"
    drift: float = 0.0  # the plant's departure from the plan that triggered it (see EnmpcOptions.drift_tol)


class EnmpcController:
    """Shrinking-horizon eNMPC: solves the rest of the day and applies the plan until the next re-solve.

    When it re-solves is ``EnmpcOptions.replan``: every ``resolve_every`` intervals ("periodic"), or only when the
    measured plant leaves the plan ("once"; "auto" chooses it for a perfect forecast, see ``reset``). A solve that
    does not converge falls back to the previous feasible plan (the nominal steady state when there is none), is
    flagged ``solver_failed`` and is retried at the next interval; a warm-started solve that fails is first retried
    once from the cold initial guess.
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
        self._price_statistic = "mean"
        self._inventory_price: float | None = None  # the day's, its end-of-day inventories are valued at
        self._once = self.options.replan == "once"
        self._path_checks = _path_checks()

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
        self._price_statistic, self._inventory_price = scenario.inventory_price, None
        # A perfect forecast is what the plan was solved on: an hourly re-solve would re-find the same plan.
        self._once = self.options.replan == "once" or (
            self.options.replan == "auto" and scenario.forecast_kind == "perfect")

    def problem(self, n_intervals: int) -> EnmpcProblem:
        return enmpc_problem(self.params, self.options, n_intervals)

    def act(self, observation: Observation) -> Action:
        k = observation.step
        if self._sump_start is None:
            self._sump_start = float(np.asarray(observation.state.x, dtype=float)[self._sump_index])
            # The scorer's price statistic of the day's prices as forecast at its start.
            day = np.asarray(observation.forecast, dtype=float)[: self.options.day_end - k]
            self._inventory_price = inventory_price(day, self._price_statistic)
        remaining = self.options.day_end - k
        if remaining <= 0:
            # Past the end of the planning horizon (a short test day): hold the last applied input.
            return Action(inputs=np.asarray(observation.previous_inputs, dtype=float), solver_status="beyond_horizon",
                          solved=False, stats={"resolved": 0.0})
        if self._plan is None:
            return self._resolve(observation, remaining, "first")
        if self._retry:
            return self._resolve(observation, remaining, "retry")
        offset = k - self._plan_start
        drift = self._drift(observation, offset)
        if self._once:
            if drift > self.options.drift_tol or self._violated(observation):
                return self._resolve(observation, remaining, "drift", drift)
        elif k % self.options.resolve_every == 0:
            return self._resolve(observation, remaining, "scheduled", drift)
        return Action(inputs=self._plan.inputs[offset].copy(), solver_status="plan", solved=False,
                      stats={"resolved": 0.0, "plan_offset": float(offset), "plan_drift": drift})

    def _drift(self, observation: Observation, offset: int) -> float:
        """Largest deviation of a measured path-constrained output (impurity, ΔT, tank, sump) from the plan's
        prediction for this interval start, in units of the constraint's range."""
        assert self._plan is not None
        return max(abs(observation.outputs[c.output] - self._plan.output(c.output)[offset - 1]) / (c.upper - c.lower)
                   for c in PATH_CONSTRAINTS)

    def _violated(self, observation: Observation) -> bool:
        """A measured output beyond a path constraint by more than the scorer counts as time in violation."""
        return any(c.violation(np.array([observation.outputs[c.output]]))[0] > threshold
                   for c, threshold in self._path_checks)

    def _resolve(self, observation: Observation, remaining: int, reason: str, drift: float = 0.0) -> Action:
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
                                    warm_start=guess, demand_mol_s=self._demand, target_sump_mol=self._sump_start,
                                    inventory_price=self._inventory_price)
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
                                        ipopt_time, predicted, warm is not None, tried, reason, drift))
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


def _path_checks() -> list[tuple[PathConstraint, float]]:
    """Each path constraint with the violation beyond which the scorer counts time in violation."""
    return [(c, VIOLATION_TIME_TOLERANCE * (c.upper - c.lower)) for c in PATH_CONSTRAINTS]
