"""Timings of the RL agents: environment steps, one policy decision, and training wall time.

Targets: a policy decision ≤ 0.2 ms; one TD3 update as fast as torch allows; 10 000 TD3 training steps ≤ 5 min
for each agent. The training benchmarks
(RL-LMPC's marked slow) run a reduced 300 steps once (pedantic, rounds=1) with ``learning_starts`` 100 and record in
``extra_info`` the 10 000-step wall time extrapolated from the training time between the 100th and 300th step
(after the random warm-up steps, evaluation time excluded). Validation is one day against references without the
eNMPC bound, cached in a temporary directory. With the project's default ``--benchmark-disable`` each runs once
as a smoke test; time them with ``-o addopts="" --benchmark-only``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents import sb3, validation
from agents.envs import make_env
from agents.training import train, training_scenarios, validation_scenarios
from benchmark.controller import ControllerConfig, Observation, make_controller
from benchmark.episode import initial_state
from benchmark.plant import evaluate_outputs

REDUCED_STEPS = 300
FULL_STEPS = 10_000
WARMUP_STEPS = 100  # learning_starts of these runs: random actions, no gradient steps


@pytest.fixture(scope="module")
def day():
    return validation_scenarios()[0]


@pytest.fixture(scope="module")
def references(params, day, tmp_path_factory):
    return validation.day_references(params, [day], bound=False)


def _stepper(env, next_action):
    """One environment step per call, the action from ``next_action()``, a new day when one ends."""
    env.reset(seed=0)

    def step():
        _, _, terminated, truncated, _ = env.step(next_action())
        if terminated or truncated:
            env.reset()

    return step


def test_bench_direct_env_step(benchmark, params, day):
    env = make_env("direct_rl", params, [day])
    # A fixed off-centre action, so the column keeps moving and IDAS takes real steps.
    action = np.array([0.3, -0.2, 0.1, 0.05], np.float32)
    benchmark(_stepper(env, lambda: action))


def test_bench_direct_env_step_random_actions(benchmark, params, day):
    """As in the warm-up and exploration of a training: the inputs move every step, and IDAS takes several times
    the steps of a held input (the fixed action above) to follow the transient each move starts."""
    actions = np.random.default_rng(0)
    benchmark(_stepper(make_env("direct_rl", params, [day]), lambda: actions.uniform(-1, 1, 4).astype(np.float32)))


def test_bench_rl_lmpc_env_step(benchmark, params, day):
    env = make_env("rl_lmpc", params, [day])
    action = np.array([0.4], np.float32)
    benchmark(_stepper(env, lambda: action))


def test_bench_policy_decision(benchmark, params, day, references, tmp_path):
    """One direct-RL decision: observation encoding, policy forward pass, action map."""
    result = train("direct_rl", steps=1, seed=0, train_scenarios=[day], eval_scenarios=[day], bound=False,
                   references=references, progress=False)
    path = tmp_path / "policy.zip"
    path.write_bytes(result.best_policy)
    controller = make_controller(ControllerConfig("direct_rl", params, {"policy_path": str(path)}))
    controller.reset(day)
    state, inputs = initial_state(params, day)
    obs = Observation(0, 0.0, evaluate_outputs(params, state, inputs), state, inputs, day.forecast(0, 144))
    action = benchmark(controller.act, obs)
    assert action.inputs.shape == (4,) and action.stats["inference_time_s"] > 0


def test_bench_td3_update(benchmark, params, day):
    """One TD3 gradient step of the default table ([256, 256], batch 256, one torch thread) on direct-RL
    transitions: the floor of a training's wall time is this times (steps − learning_starts)."""
    torch.set_num_threads(1)
    kwargs = {**sb3.hyperparameters("TD3"), "learning_starts": 256}
    model = sb3.algorithm_class("TD3")("MlpPolicy", make_env("direct_rl", params, [day]), seed=0, device="cpu",
                                       **kwargs)
    model.learn(total_timesteps=300)  # fills the buffer past one batch and sets up the logger
    benchmark(model.train, gradient_steps=1, batch_size=kwargs["batch_size"])
    assert model._n_updates > 300 - 256


def _bench_training(benchmark, agent: str, day, references) -> None:
    def run():
        return train(agent, steps=REDUCED_STEPS, seed=0, train_scenarios=training_scenarios()[:60],
                     eval_scenarios=[day], eval_every=WARMUP_STEPS, algo_kwargs={"learning_starts": WARMUP_STEPS},
                     bound=False, references=references, progress=False)

    result = benchmark.pedantic(run, rounds=1, iterations=1)
    curve = result.curve.set_index("timesteps")
    # The evaluation at learning_starts is skipped (it would repeat step 0's): time from the first one after it.
    warm = 2 * WARMUP_STEPS
    t_warm, t_end = curve.loc[warm, "train_time_s"], curve.loc[REDUCED_STEPS, "train_time_s"]
    per_step = (t_end - t_warm) / (REDUCED_STEPS - warm)
    benchmark.extra_info["train_s_per_step"] = per_step
    benchmark.extra_info["extrapolated_10k_train_s"] = t_warm + per_step * (FULL_STEPS - warm)
    benchmark.extra_info["eval_s_per_day"] = result.eval_time_s / len(curve)
    assert result.timesteps == REDUCED_STEPS and result.algo == "TD3"
    assert list(curve.index) == [0, warm, REDUCED_STEPS]


def test_bench_training_direct_rl(benchmark, day, references):
    _bench_training(benchmark, "direct_rl", day, references)


@pytest.mark.slow
def test_bench_training_rl_lmpc(benchmark, day, references):
    _bench_training(benchmark, "rl_lmpc", day, references)
