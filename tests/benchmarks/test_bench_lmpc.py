"""Timings of one LMPC decision at the default size (horizon 16, 4 input moves, 48 slacks).

Target: the direct PIQP backend ≤ 1 ms median per QP (matrices built and solved); cvxpy + PIQP solves the same
QP for comparison. The whole decision adds the successive linearisation and the prediction matrices. With the
project's default ``--benchmark-disable`` each benchmark runs once as a smoke test; time them with
``-o addopts="" --benchmark-only``.
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.lmpc import Lmpc, LmpcOptions

# A decision in the middle of a setpoint step: the plant has been pushed towards 22 mol/s for one interval,
# the new setpoint asks for 23 mol/s, so the QP has active input bounds and a moving column.
STEP_INPUTS = np.array([47.0, 0.04, 0.518, 1.2])
SETPOINT = 23.0


@pytest.fixture(scope="module")
def decision(params, nominal):
    from benchmark.plant import Stepper

    state, _ = nominal
    state = Stepper(params).step(state, STEP_INPUTS).state
    lmpc = Lmpc(params, LmpcOptions())
    return lmpc, state, lmpc.qp_data(state, STEP_INPUTS, SETPOINT)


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


def test_bench_whole_decision_direct(benchmark, decision):
    lmpc, state, _ = decision
    solution = benchmark(lmpc.solve, state, STEP_INPUTS, SETPOINT)
    assert not solution.failed
    assert solution.predicted_outputs[-1, 0] == pytest.approx(SETPOINT, abs=0.05)
