"""Median wall times of one LMPC decision, its parts and the RL-LMPC environment step, for the checkout this
script is run from (its packages are imported from the working directory), with one BLAS thread.

Compare two checkouts in one session by alternating them, so that both see the same machine load:

    for i in 1 2 3; do for c in <before> <after>; do (cd $c && python <this script> --label $c); done; done

Uses only interfaces both sides have (Lmpc.solve, qp_data, solve_qp, linearise, discrete_output_model,
prediction_matrices, make_env). The decision is timed alternating between two plant states an interval apart, so
that every call re-linearises; "decision, same point" repeats one state (a kept model, where there is one).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.getcwd())  # the checkout the script is run from, not the one it lives in

import numpy as np

STEP_INPUTS = np.array([47.0, 0.04, 0.518, 1.2])  # as tests/benchmarks/test_bench_lmpc.py: a moving column
SETPOINT = 23.0


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default=os.getcwd())
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()

    from agents.envs import make_env
    from agents.training import validation_scenarios
    from baselines.lmpc import Lmpc, LmpcOptions, prediction_matrices, product_range
    from baselines.lmpc.model import discrete_output_model, prediction_model
    from benchmark.executors import worker_init
    from benchmark.plant import (
        PlantParameters,
        Stepper,
        TargetCalculator,
        linearise,
        steady_state,
        target_calculator,
    )

    worker_init()  # as a run's worker does; after the imports: it limits the BLAS libraries loaded by then
    params = PlantParameters()
    stepper = Stepper(params)
    state0, _ = steady_state(params)
    s1 = stepper.step(state0, STEP_INPUTS).state
    s2 = stepper.step(s1, STEP_INPUTS).state
    lmpc = Lmpc(params, LmpcOptions())
    demand, dt = lmpc.demand_mol_s, lmpc.options.dt_s
    turn = [0]

    def alternating_decision():
        turn[0] ^= 1
        lmpc.solve(s1 if turn[0] else s2, STEP_INPUTS, SETPOINT)

    model = prediction_model(discrete_output_model(params, s1, STEP_INPUTS, demand, dt), None)
    data = lmpc.qp_data(s1, STEP_INPUTS, SETPOINT)
    r = args.repeats
    times = {
        "decision (re-linearised)": median_ms(alternating_decision, r),
        "decision (same point)": median_ms(lambda: lmpc.solve(s1, STEP_INPUTS, SETPOINT), r),
        "linearise": median_ms(lambda: linearise(params, s1, STEP_INPUTS, demand), r),
        "linearise + discretise": median_ms(lambda: discrete_output_model(params, s1, STEP_INPUTS, demand, dt), r),
        "prediction_matrices": median_ms(lambda: prediction_matrices(model, np.zeros(model.a.shape[0]), 16), r),
        "qp solve": median_ms(lambda: lmpc.solve_qp(data), r),
    }
    day = validation_scenarios()[0]
    # Solve the target calculator's grid first (training does so once per process): time the steps, not Ipopt.
    calculator = target_calculator(params, day.demand_mol_s, day.initial_tank_mol)
    lo, hi = product_range(params)
    for setpoint in np.arange(lo, hi, TargetCalculator.GRID_MOL_S / 2):
        calculator.outputs(setpoint)
    for name, actions in (("env step, action 0.4", None), ("env step, random actions", np.random.default_rng(0))):
        env = make_env("rl_lmpc", params, [day])
        env.reset(seed=0)

        def step(env=env, actions=actions):
            action = np.array([0.4], np.float32) if actions is None else actions.uniform(-1, 1, 1).astype(np.float32)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

        times[f"rl_lmpc {name}"] = median_ms(step, min(r, 200))
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(json.dumps({"label": args.label, "loadavg": load, "ms": times}))


if __name__ == "__main__":
    main()
