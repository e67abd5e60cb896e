"""eNMPC timings: NLP build, a bound day (closed loop with the default options: one cold solve on a perfect forecast,
its plan replayed through the plant; target ≤ 15 s on one core), the cold full-day solve, and a warm hourly re-solve
of the "periodic" mode (target ≤ 5 s).

Run: .venv/bin/python -m pytest tests/benchmarks/test_bench_enmpc.py --benchmark-only -o addopts="" -q
Each case runs 1-3 rounds to bound the wall time; the Ipopt iteration counts go into ``extra_info``.
"""

from __future__ import annotations

import pytest

from baselines.enmpc import EnmpcController, EnmpcOptions, EnmpcProblem, enmpc_problem
from benchmark.controller import ControllerConfig
from benchmark.episode import STEPS_PER_DAY, initial_state, run_episode
from benchmark.plant import PlantParameters, Stepper
from benchmark.scenarios import get_set

PARAMS = PlantParameters()
DAYS = ("volatile", "negative", "calm")
RESOLVE_EVERY = 4
_COLD: dict[str, object] = {}  # cold solutions, reused as the warm start of the re-solve


def _day(set_name: str):
    scenario = get_set(set_name)[0]
    state, inputs = initial_state(PARAMS, scenario)
    return scenario, state, inputs


def _cold_solve(set_name: str):
    scenario, state, inputs = _day(set_name)
    problem = enmpc_problem(PARAMS, EnmpcOptions(), STEPS_PER_DAY)
    return problem.solve(state.x, state.z, scenario.prices, inputs, demand_mol_s=scenario.demand_mol_s)


@pytest.mark.slow
def test_bench_build_full_day_nlp(benchmark):
    problem = benchmark.pedantic(EnmpcProblem, args=(PARAMS, EnmpcOptions(), STEPS_PER_DAY), rounds=3,
                                 iterations=1)
    benchmark.extra_info.update(variables=problem.n_w, build_time_s=problem.build_time_s)
    assert problem.build_time_s < 10.0


@pytest.mark.slow
@pytest.mark.parametrize("set_name", DAYS)
def test_bench_bound_day(benchmark, set_name):
    """The whole closed-loop day as the runner plays the bound (problem built outside the timing)."""
    scenario = get_set(set_name)[0]
    enmpc_problem(PARAMS, EnmpcOptions(), STEPS_PER_DAY)

    def day():
        controller = EnmpcController(ControllerConfig("enmpc", PARAMS))
        return controller, run_episode(controller, scenario, PARAMS)

    controller, episode = benchmark.pedantic(day, rounds=1, iterations=1)
    first = controller.history[0]
    benchmark.extra_info.update(solves=len(controller.history), iterations=first.iterations,
                                coarse_iterations=first.coarse_iterations, solve_time_s=first.solve_time_s)
    assert episode.status == "ok", episode.error
    assert all(h.success for h in controller.history)


@pytest.mark.slow
@pytest.mark.parametrize("set_name", DAYS)
def test_bench_cold_full_day_solve(benchmark, set_name):
    enmpc_problem(PARAMS, EnmpcOptions(), STEPS_PER_DAY)  # build outside the timing
    sol = benchmark.pedantic(_cold_solve, args=(set_name,), rounds=1, iterations=1)
    _COLD[set_name] = sol
    benchmark.extra_info.update(iterations=sol.iterations, status=sol.status, ipopt_time_s=sol.ipopt_time_s)
    assert sol.success, sol.status


@pytest.mark.slow
@pytest.mark.parametrize("set_name", DAYS)
def test_bench_warm_hourly_resolve(benchmark, set_name):
    """The re-solve one hour into the day, from the plant state and the shifted primal-dual solution."""
    scenario, state, _ = _day(set_name)
    cold = _COLD.get(set_name) or _cold_solve(set_name)
    stepper = Stepper(PARAMS)
    for u in cold.inputs[:RESOLVE_EVERY]:
        state = stepper.step(state, u, scenario.demand_mol_s).state
    problem = enmpc_problem(PARAMS, EnmpcOptions(), STEPS_PER_DAY - RESOLVE_EVERY)
    warm = cold.warm_start.shifted(RESOLVE_EVERY)

    def resolve():
        return problem.solve(state.x, state.z, scenario.prices[RESOLVE_EVERY:], cold.inputs[RESOLVE_EVERY - 1],
                             warm_start=warm, demand_mol_s=scenario.demand_mol_s)

    sol = benchmark.pedantic(resolve, rounds=3, iterations=1)
    benchmark.extra_info.update(iterations=sol.iterations, status=sol.status, ipopt_time_s=sol.ipopt_time_s)
    assert sol.success, sol.status
