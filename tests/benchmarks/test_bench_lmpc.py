"""Timings of one LMPC decision at the default size (horizon 16, 4 input moves, 48 slacks).

Target: the direct PIQP backend ≤ 1 ms median per QP (matrices built and solved); cvxpy + PIQP solves the same
QP for comparison. The whole decision adds the successive linearisation and the prediction matrices; it is timed
re-linearising at every call (alternating between two states an interval apart) and at a point whose model is
kept (``LmpcOptions.relinearise_tol``). The RL-LMPC environment step with seeded random actions (as in
training's exploration, so the model is re-linearised and the target calculator looks up fresh setpoints) adds to
tests/benchmarks/test_bench_agents.py's fixed-action step. With the project's default ``--benchmark-disable``
each benchmark runs once as a smoke test; time them with ``-o addopts="" --benchmark-only``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from baselines.lmpc import Lmpc, LmpcOptions, product_range
from benchmark.plant import TargetCalculator

# A decision in the middle of a setpoint step: the plant has been pushed towards 22 mol/s for one interval,
# the new setpoint asks for 23 mol/s, so the QP has active input bounds and a moving column.
STEP_INPUTS = np.array([47.0, 0.04, 0.518, 1.2])
SETPOINT = 23.0


@pytest.fixture(scope="module")
def states(params, nominal):
    """The plant after one and two intervals of STEP_INPUTS."""
    from benchmark.plant import Stepper

    stepper = Stepper(params)
    first = stepper.step(nominal[0], STEP_INPUTS).state
    return first, stepper.step(first, STEP_INPUTS).state


@pytest.fixture(scope="module")
def decision(params, states):
    lmpc = Lmpc(params, LmpcOptions())
    return lmpc, states[0], lmpc.qp_data(states[0], STEP_INPUTS, SETPOINT)


def test_bench_qp_direct_piqp(benchmark, decision):
    lmpc, _, data = decision
    result = benchmark(lmpc.solve_qp, data, "piqp")
    assert result.ok


def test_bench_qp_cvxpy_piqp(benchmark, decision):
    lmpc, _, data = decision
    lmpc.solve_qp(data, "cvxpy")  # the first solve compiles the DPP problem; time the re-solves
    result = benchmark(lmpc.solve_qp, data, "cvxpy")
    assert result.ok
    direct = lmpc.solve_qp(data, "piqp")
    assert np.abs(lmpc.inputs_from_v(result.v) - lmpc.inputs_from_v(direct.v)).max() < 1e-6 * 20.0


def test_bench_whole_decision_direct(benchmark, params, states):
    lmpc = Lmpc(params, LmpcOptions())
    assert lmpc.linearisation_distance(
        lmpc._model_matrices(states[0], STEP_INPUTS).model, states[1], STEP_INPUTS) > lmpc.options.relinearise_tol
    turn = itertools.cycle(states)
    solution = benchmark(lambda: lmpc.solve(next(turn), STEP_INPUTS, SETPOINT))
    assert not solution.failed
    assert solution.predicted_outputs[-1, 0] == pytest.approx(SETPOINT, abs=0.05)


def test_bench_whole_decision_model_kept(benchmark, params, states):
    lmpc = Lmpc(params, LmpcOptions())
    solution = benchmark(lmpc.solve, states[0], STEP_INPUTS, SETPOINT)
    assert not solution.failed
    assert solution.predicted_outputs[-1, 0] == pytest.approx(SETPOINT, abs=0.05)


def test_bench_rl_lmpc_env_step_random_actions(benchmark, params):
    from agents.envs import make_env
    from agents.training import validation_scenarios

    env = make_env("rl_lmpc", params, validation_scenarios()[:1])
    env.reset(seed=0)
    if not benchmark.disabled:
        # Training solves each grid point of the target calculator once per process (one demand, ≈110 points);
        # solved here first, so the timing is of the steps that follow, not of Ipopt.
        calculator = env.action_map._lmpc.calculator
        lo, hi = product_range(params)
        for setpoint in np.arange(lo, hi, TargetCalculator.GRID_MOL_S / 2):
            calculator.outputs(setpoint)
    actions = np.random.default_rng(0)

    def step():
        _, _, terminated, truncated, _ = env.step(actions.uniform(-1.0, 1.0, 1).astype(np.float32))
        if terminated or truncated:
            env.reset()

    benchmark(step)
