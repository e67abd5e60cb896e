"""Trained policies as controllers: they play a day like the environment and replay from the store with the
options they were trained with."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stored import short_training

from agents import sb3, training
from agents.envs import make_env
from agents.observations import EnvOptions
from agents.policy import deterministic_action
from agents.rewards import EconomicReward, SeedReward, reward_from_options
from agents.training import train, training_scenarios
from baselines.lmpc import LmpcOptions, product_range
from benchmark.controller import ControllerConfig, Observation, make_controller
from benchmark.episode import initial_state, run_episode, score_episode
from benchmark.plant import evaluate_outputs
from benchmark.records import TrainingRecord
from benchmark.store import Store

# --------------------------------------------------------------------------------------------- policies


def _observation_of(params, day):
    state, inputs = initial_state(params, day)
    return Observation(0, 0.0, evaluate_outputs(params, state, inputs), state, inputs, day.forecast(0, 144))


def test_direct_policy_controller_plays_a_day_like_the_env(params, direct_run, day, tmp_path):
    path = tmp_path / "direct.zip"
    path.write_bytes(direct_run.best_policy)
    controller = make_controller(ControllerConfig("direct_rl", params, {"policy_path": str(path)}))
    episode = run_episode(controller, day, params)
    assert episode.status == "ok", episode.error
    # The controller observes as the env does (its previous action included) and maps actions the same way.
    model = sb3.load_model(direct_run.best_policy, "TD3")
    env = make_env("direct_rl", params, [day])
    obs, _ = env.reset(options={"scenario": day})
    costs, done = [], False
    while not done:
        obs, _, done, _, info = env.step(model.predict(obs, deterministic=True)[0])
        costs.append(info["cost"])
    assert episode.trajectory["step_cost"].to_numpy() == pytest.approx(costs, rel=1e-9)
    controller.reset(day)
    action = controller.act(_observation_of(params, day))
    assert action.inputs.shape == (4,) and 0 < action.stats["inference_time_s"] < 0.1


@pytest.mark.parametrize("algo", ["TD3", "SAC", "PPO"])
def test_deterministic_action_is_what_predict_returns(params, day, algo):
    env = make_env("rl_lmpc", params, [day])
    model = sb3.algorithm_class(algo)("MlpPolicy", env, seed=0, device="cpu")
    model.policy.set_training_mode(True)  # as SB3 leaves it after a gradient step
    observations = np.random.default_rng(0).uniform(-3, 3, (20, *env.observation_space.shape)).astype(np.float32)
    for obs in observations:
        expected, _ = model.policy.predict(obs, deterministic=True)
        model.policy.set_training_mode(True)
        assert np.array_equal(deterministic_action(model.policy, obs), expected)
    assert not model.policy.training


def test_policies_round_trip_through_the_store(params, direct_run, day, tmp_path):
    store = Store(tmp_path / "results.db")
    with pytest.raises(ValueError, match="direct_rl needs a trained policy"):
        make_controller(ControllerConfig("direct_rl", params, {}, seed=0))
    record = _save(store, "r1", direct_run)
    config = ControllerConfig("direct_rl", params, {}, seed=0, policy=store.trained_policy(record.training_hash))
    curves = store.learning_curves("r1")
    assert len(curves) == 3 and list(curves["timesteps"]) == [0, 150, 200]
    (policy_row,) = store.policies("r1").itertuples()
    algo, policy = policy_row.algo, store.trained_policy(policy_row.training_hash).policy
    meta = json.loads(policy_row.meta)
    assert algo == "TD3" and policy == direct_run.best_policy
    assert meta["best_timesteps"] == direct_run.best_timesteps and meta["validation_days"] == [day.name]
    controller = make_controller(config)
    controller.reset(day)
    assert controller.act(_observation_of(params, day)).inputs.shape == (4,)
    path = tmp_path / "direct.zip"
    path.write_bytes(direct_run.best_policy)
    with pytest.raises(ValueError, match="other agent"):  # a 4-action policy cannot drive the LMPC
        make_controller(ControllerConfig("rl_lmpc", params, {"policy_path": str(path)}))
    with pytest.raises(ValueError, match="observes 25 values"):  # nor be played with other observation options
        make_controller(ControllerConfig("direct_rl", params, {"policy_path": str(path), "env": {"price_hours": 6}}))


def _save(store, run_id, result):
    """Store a training result as the runner stores a training cell's (under a made-up training hash)."""
    record = TrainingRecord(f"test-{result.agent}-{result.seed}", result.agent, result.seed, "ok", None, result.algo,
                            result.best_policy, training.outcome_meta(result), result.curve, result.wall_time_s)
    store.ensure_run(run_id, {}, replace_manifest=False)
    store.write_training(record, run_id)
    return record


def _store_and_load(result, params, tmp_path, agent):
    store = Store(tmp_path / "r.db")
    record = _save(store, "run", result)
    config = ControllerConfig(agent, params, {}, seed=result.seed, policy=store.trained_policy(record.training_hash))
    return store, make_controller(config)


def _replays_the_final_evaluation(controller, result, params, day):
    """The stored policy (the final one: no candidate in a 2-step run) plays the day as its last evaluation."""
    episode = run_episode(controller, day, params)
    assert episode.status == "ok", episode.error
    last = result.curve.iloc[-1]
    assert result.best_timesteps == last["timesteps"] == result.timesteps
    assert score_episode(episode.trajectory, day, params)["adjusted_cost"] == pytest.approx(last["eval_cost"],
                                                                                            rel=1e-12)


def test_direct_policy_replays_with_its_stored_options(params, day, references, tmp_path):
    env_options = {"observation": "seed", "action": "seed"}
    reward = {"kind": "seed", "terminal_weight": 5_000.0}
    result = train(**short_training(steps=2, eval_every=1_000, learning_starts=None), seed=3, train_scenarios=[day],
                   eval_scenarios=[day], references=references, env_options=env_options, reward=reward)
    store, controller = _store_and_load(result, params, tmp_path, "direct_rl")
    assert controller.encoder.options == EnvOptions(**env_options)
    assert len(controller.encoder.names) == 17 and controller.action_map.kind == "seed"
    meta = store.trained_policy("test-direct_rl-3").meta
    assert reward_from_options(meta["config"]["reward"]) == SeedReward(terminal_weight=5_000.0)
    _replays_the_final_evaluation(controller, result, params, day)


def test_rl_lmpc_policy_replays_with_its_stored_options(params, day, references, tmp_path):
    result = train(**short_training("rl_lmpc", steps=2, eval_every=1_000, learning_starts=None), seed=1,
                   train_scenarios=[day], eval_scenarios=[day], references=references,
                   env_options={"price_hours": 24}, lmpc_options={"horizon": 8}, reward={"terminal_weight": 30.0})
    store, controller = _store_and_load(result, params, tmp_path, "rl_lmpc")
    assert controller.encoder.options == EnvOptions(price_hours=24)
    assert len(controller.encoder.names) == 4 + 24 + 3 + 2 + 1
    assert controller.action_map.options == LmpcOptions(horizon=8)
    meta = store.trained_policy("test-rl_lmpc-1").meta
    assert reward_from_options(meta["config"]["reward"]) == EconomicReward(terminal_weight=30.0)
    _replays_the_final_evaluation(controller, result, params, day)
    # The LMPC options of the experiment override the stored ones.
    policy = store.trained_policy("test-rl_lmpc-1")
    override = make_controller(ControllerConfig("rl_lmpc", params, {"lmpc": {"horizon": 12}}, seed=1, policy=policy))
    assert override.action_map.options == LmpcOptions(horizon=12)


@pytest.mark.slow
def test_short_rl_lmpc_training_and_its_policy_as_a_controller(params, day, references, tmp_path):
    result = train(**short_training("rl_lmpc", steps=150, eval_every=75, learning_starts=100), seed=1,
                   train_scenarios=training_scenarios()[:30], eval_scenarios=[day], references=references)
    assert list(result.curve["timesteps"]) == [0, 150]
    assert list(result.curve["candidate"]) == [False, True] and result.best_timesteps == 150
    assert result.curve["eval_violation_h"].max() < 1.0  # the LMPC keeps the plant near its constraints
    path = tmp_path / "rl_lmpc.zip"
    path.write_bytes(result.best_policy)
    controller = make_controller(ControllerConfig("rl_lmpc", params, {"policy_path": str(path)}, seed=1))
    episode = run_episode(controller, day, params)
    assert episode.status == "ok", episode.error
    assert len(episode.trajectory) == 96 and not episode.trajectory["solver_failed"].any()
    controller.reset(day)
    stats = controller.act(_observation_of(params, day)).stats
    lo, hi = product_range(params)
    assert stats["inference_time_s"] > 0 and stats["lmpc_solve_time_s"] > 0
    assert lo <= stats["product_setpoint_mol_s"] <= hi


def test_unknown_policy_option_and_missing_file(params, tmp_path):
    with pytest.raises(ValueError, match="policy_path, algo, lmpc, env"):
        make_controller(ControllerConfig("direct_rl", params, {"policy": "x"}))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_controller(ControllerConfig("direct_rl", params, {"policy_path": str(tmp_path / "none.zip")}))
