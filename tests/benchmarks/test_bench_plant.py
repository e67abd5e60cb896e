"""Timings of the plant stepper: one 900-s control interval and one simulated day of 96 intervals.

Targets: a step ≤ 20 ms (stretch ≤ 5 ms), a day ≤ 2 s. With the project's default ``--benchmark-disable`` each
benchmark runs once as a smoke test; time them with ``-o addopts="" --benchmark-only``.
"""

from __future__ import annotations

import numpy as np

from benchmark.plant import PlantParameters, PlantState, Stepper

DAY_STEPS = 96


def varying_day_inputs(params: PlantParameters, drain: float, seed: int = 3) -> np.ndarray:
    """A new random input level inside the box every 4 intervals; drain within ±0.4 of the balancing drain."""
    rng = np.random.default_rng(seed)
    lo, hi = params.bounds.as_arrays()
    levels = rng.uniform(lo, hi, size=(DAY_STEPS // 4, 4))
    levels[:, 3] = np.clip(drain + rng.uniform(-0.4, 0.4, DAY_STEPS // 4), lo[3], hi[3])
    return np.repeat(levels, 4, axis=0)


def run_day(stepper: Stepper, state: PlantState, inputs: np.ndarray) -> PlantState:
    for u in inputs:
        state = stepper.step(state, u).state
    return state


def test_bench_one_step_after_an_input_step(benchmark, params, nominal):
    state, u0 = nominal
    stepper = Stepper(params)
    u = u0.copy()
    u[0] += 1.0  # +1 mol/s air: the algebraics jump and the column moves, so IDAS takes real steps
    result = benchmark(stepper.step, state, u)
    assert result.outputs["product_mol_s"] > params.demand_mol_s
    assert not np.allclose(result.state.x, state.x)


def test_bench_day_with_varying_inputs(benchmark, params, nominal):
    state, u0 = nominal
    stepper = Stepper(params)
    inputs = varying_day_inputs(params, float(u0[3]))
    final = benchmark.pedantic(run_day, args=(stepper, state, inputs), rounds=5, iterations=1, warmup_rounds=1)
    assert np.all(np.isfinite(final.x))
    assert final.x[stepper.layout.tank] != state.x[stepper.layout.tank]
