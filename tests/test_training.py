"""Training of the RL agents: the SB3 hyperparameter table, short trainings with learning curves and
checkpoints, stops, sample efficiency.

Trainings here are a few hundred steps on one validation day, with references computed without the eNMPC bound
(the `day`, `references` and `direct_run` fixtures of conftest.py)."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pandas as pd
import pytest
import torch
from stored import short_training

from agents import sb3, training
from agents.actions import DirectActionMap
from agents.envs import day_context, make_env
from agents.observations import EnvOptions
from agents.policy import PolicyController
from agents.rewards import EconomicReward, reward_from_options, trajectory_rewards
from agents.sample_efficiency import sample_efficiency, steps_to_fraction
from agents.training import train
from benchmark.episode import run_episode, score_episode

# --------------------------------------------------------------------------------------------- SB3 table


def test_hyperparameter_table_and_presets():
    assert sb3.DEFAULT_ALGO == "TD3"
    td3 = sb3.hyperparameters("TD3")
    assert td3 == {"learning_starts": 1_000, "batch_size": 256, "gamma": 1.0, "buffer_size": 200_000,
                   "policy_kwargs": {"net_arch": [256, 256], "optimizer_kwargs": {"fused": True}},
                   "learning_rate": 1e-3}
    assert sb3.hyperparameters("sac")["learning_rate"] == 3e-4
    assert sb3.hyperparameters("DDPG", "sb3") == {}
    assert sb3.hyperparameters("TD3", overrides={"learning_starts": 100})["learning_starts"] == 100
    assert sb3.hyperparameters("TD3")["learning_starts"] == 1_000  # overrides do not stick
    noise = sb3.action_noise("TD3", 4)
    assert noise is not None and np.allclose(noise._sigma, 0.1)
    assert sb3.action_noise("SAC", 4) is None
    with pytest.raises(ValueError, match="unknown hyperparameter preset 'zoo'; valid: tuned, sb3"):
        sb3.hyperparameters("TD3", "zoo")
    with pytest.raises(ValueError, match="A2C, DDPG, PPO, SAC, TD3, DQN, QRDQN, TQC, CrossQ"):
        sb3.hyperparameters("HER")


def test_tuned_agents_discount_as_the_economic_reward_is_shaped():
    # The shaping leaves the optimal policy alone only for the return discounted with the shaping's own γ.
    for algo in ("TD3", "DDPG", "SAC", "TQC", "CrossQ", "DQN", "QRDQN"):
        assert sb3.hyperparameters(algo)["gamma"] == EconomicReward().gamma == 1.0


# --------------------------------------------------------------------------------------------- known bugs


def test_hyperparameter_tables_are_independent_of_the_models_built_from_them(params, day, monkeypatch):
    """Building a SAC model from its table must leave the TD3 table as documented (and TD3 buildable)."""
    from stable_baselines3 import SAC, TD3

    monkeypatch.setattr(sb3, "TUNED", copy.deepcopy(sb3.TUNED))  # keep the damage out of the other tests
    env = make_env("direct_rl", params, [day])
    SAC("MlpPolicy", env, device="cpu", **sb3.hyperparameters("SAC"))
    assert sb3.hyperparameters("TD3")["policy_kwargs"] == {"net_arch": [256, 256], "optimizer_kwargs": {"fused": True}}
    TD3("MlpPolicy", env, device="cpu", **sb3.hyperparameters("TD3"))


def test_policy_arguments_override_the_tables_key_by_key():
    smaller = sb3.hyperparameters("TD3", overrides={"policy_kwargs": {"net_arch": [64, 64]}, "gamma": 0.99})
    assert smaller["policy_kwargs"] == {"net_arch": [64, 64], "optimizer_kwargs": {"fused": True}}
    assert smaller["gamma"] == 0.99 and sb3.hyperparameters("TD3")["policy_kwargs"]["net_arch"] == [256, 256]
    assert sb3.hyperparameters("TD3", "sb3", {"policy_kwargs": {"net_arch": [8]}}) == {
        "policy_kwargs": {"net_arch": [8]}}
# --------------------------------------------------------------------------------------------- training


def test_short_direct_training_gives_a_curve_and_a_checkpoint(direct_run, day):
    curve = direct_run.curve
    assert list(curve["timesteps"]) == [0, 150, 200]  # 50 and 100: not after learning_starts, skipped
    assert {"eval_capture_pct", "eval_savings_pct", "eval_return", "eval_cost", "eval_violation_h",
            "eval_terminal_dev_pct", "eval_failed_days", "candidate", "wall_time_s", "train_time_s"} <= set(curve)
    assert curve["eval_capture_pct"].isna().all()  # no bound: ranked by pooled savings
    assert np.all(np.isfinite(curve["eval_return"])) and np.all(curve["eval_cost"] > 0)
    assert direct_run.algo == "TD3" and direct_run.config["algo"] == "TD3"  # the default algorithm
    assert direct_run.best_policy[:2] == b"PK" and direct_run.final_policy[:2] == b"PK"  # SB3 zips
    assert direct_run.timesteps == 200 and not direct_run.interrupted
    assert direct_run.validation_days == (day.name,)
    assert direct_run.final_score == curve["eval_savings_pct"].iloc[-1]
    config = direct_run.config
    # The documented defaults (the shaping undiscounted whatever the algorithm's γ).
    assert config["reward"] == {"kind": "economic", "reward_scale": 0.1, "path_weight": 100.0, "path_weights": {},
                                "path_cap": 50.0, "terminal_weight": 20.0, "terminal_tolerance_mol": 34_560.0,
                                "failure_penalty": 1_000.0, "gamma": 1.0, "shaping": "inventory"}
    assert config["env_options"] == EnvOptions().record() and config["lmpc_options"] is None
    assert config["hyperparameters"]["learning_starts"] == 100 and config["action_noise_sigma"] == 0.1


def test_no_checkpoint_from_before_learning_starts(direct_run, params, day):
    """The step-0 policy is untrained: it starts the curve, never ships; evaluations up to learning_starts (100)
    are skipped (they would score the same initialisation again)."""
    curve = direct_run.curve
    assert list(curve["candidate"]) == [False, True, True] and curve["timesteps"].iloc[1] > 100
    assert direct_run.best_timesteps > 100
    candidates = curve[curve["candidate"]]
    assert direct_run.best_score == candidates["eval_savings_pct"].max()
    best_row = candidates[candidates["eval_savings_pct"] == direct_run.best_score].iloc[0]  # the earliest
    assert direct_run.best_timesteps == best_row["timesteps"]
    # The shipped bytes are the policy that scored that: replayed, it reproduces the evaluation.
    model = sb3.load_model(direct_run.best_policy, "TD3")
    controller = PolicyController("direct_rl", model, DirectActionMap(params), EnvOptions())
    result = run_episode(controller, day, params)
    assert result.status == "ok", result.error
    assert score_episode(result.trajectory, day, params)["adjusted_cost"] == pytest.approx(best_row["eval_cost"],
                                                                                           rel=1e-12)
    reward = reward_from_options(direct_run.config["reward"])
    episode_return = trajectory_rewards(result.trajectory, reward, day_context(params, day),
                                        day.initial_tank_mol).sum()
    assert episode_return == pytest.approx(best_row["eval_return"], rel=1e-9)


def test_same_seed_gives_the_same_curve(direct_run, day, train_days, references):
    again = train(**short_training(), seed=0, train_scenarios=train_days, eval_scenarios=[day], references=references)
    cols = [c for c in direct_run.curve.columns if not c.endswith("time_s")]
    pd.testing.assert_frame_equal(again.curve[cols], direct_run.curve[cols], check_exact=True)
    # The same checkpoint (the zips differ only in their time stamps): the same weights.
    params_a = sb3.load_model(again.best_policy, "TD3").policy.state_dict()
    params_b = sb3.load_model(direct_run.best_policy, "TD3").policy.state_dict()
    assert params_a.keys() == params_b.keys()
    assert all(torch.equal(params_a[k], params_b[k]) for k in params_a)
    # The policy changed during learning (not a trivially constant curve).
    assert direct_run.curve["eval_cost"].nunique() > 1


def test_the_reward_shapes_with_its_own_gamma_not_the_algorithms(day, references):
    result = train(**short_training(steps=1, eval_every=1_000, algo_kwargs={"gamma": 0.95}), seed=0,
                   train_scenarios=[day], eval_scenarios=[day], references=references,
                   reward={"path_cap": 20.0})
    assert result.config["reward"]["gamma"] == 1.0 and result.config["reward"]["path_cap"] == 20.0
    assert result.config["hyperparameters"]["gamma"] == 0.95
    assert list(result.curve["timesteps"]) == [0, 1]
    # A budget within learning_starts has no candidate: the policy at the end is kept, not a step-0 snapshot.
    assert result.best_timesteps == result.timesteps == 1


def test_ctrl_c_keeps_the_best_checkpoint(day, references, monkeypatch):
    original = training._EvalCallback._on_step

    def interrupt_at_130(self):
        if self.model.num_timesteps == 130:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(training._EvalCallback, "_on_step", interrupt_at_130)
    result = train(**short_training(steps=1_000, learning_starts=50), seed=0, train_scenarios=[day],
                   eval_scenarios=[day], references=references)
    assert result.interrupted and result.timesteps < 1_000
    assert list(result.curve["timesteps"]) == [0, 100]
    assert list(result.curve["candidate"]) == [False, True]
    assert result.best_timesteps == 100 and result.best_score == result.curve["eval_savings_pct"].iloc[1]
    assert result.best_policy[:2] == b"PK"


def test_a_stop_request_ends_training_even_when_a_solver_swallowed_the_ctrl_c(day, references):
    from benchmark.stop import STOP_REQUESTED

    STOP_REQUESTED.set()  # what the run's signal handler records before the solver eats the KeyboardInterrupt
    try:
        result = train(**short_training(steps=1_000, learning_starts=50), seed=0, train_scenarios=[day],
                       eval_scenarios=[day], references=references)
    finally:
        STOP_REQUESTED.clear()
    assert result.interrupted and result.timesteps <= 1


def test_an_agent_registered_under_another_name_trains_its_own_environment(params, day, references):
    from agents.training_options import Sb3TrainingOptions
    from benchmark.experiment import TrainingSpec
    from benchmark.training import TrainingCell

    spec = TrainingSpec(steps=2, eval_every=1_000, bound=False, train_days=day.name, validation_days=day.name)
    cell = TrainingCell("rl_lmpc_50k", 0, spec, Sb3TrainingOptions(), "economic", params,
                        "agents.training:RL_LMPC_TRAINER", references=tuple(references))
    outcome = training.RL_LMPC_TRAINER.train(cell)
    assert outcome.meta["config"]["agent"] == "rl_lmpc"
    assert sb3.load_model(outcome.policy, outcome.algo).action_space.shape == (1,)  # the setpoint, not 4 inputs


def test_unknown_algorithm_agent_or_options_are_rejected():
    with pytest.raises(ValueError, match="A2C, DDPG, PPO, SAC, TD3, DQN, QRDQN, TQC, CrossQ"):
        train("direct_rl", algo="DQNX", steps=10)
    with pytest.raises(ValueError, match="valid agents"):
        train("lmpc", steps=10)
    with pytest.raises(ValueError, match="steps and eval_every"):
        train("direct_rl", steps=0)
    with pytest.raises(ValueError, match="unknown sampling 'best'"):
        train("direct_rl", steps=10, sampling="best")
    with pytest.raises(ValueError, match="unknown hyperparameter preset"):
        train("direct_rl", steps=10, preset="zoo")
    with pytest.raises(ValueError, match="unknown economic reward option"):
        train("direct_rl", steps=10, reward={"lambda": 1.0})
    with pytest.raises(ValueError, match="unknown observation/action option"):
        train("direct_rl", steps=10, env_options={"obs": "seed"})
    with pytest.raises(ValueError, match="at least one validation scenario"):
        train("direct_rl", steps=10, eval_scenarios=[])


# --------------------------------------------------------------------------------------------- sample efficiency


def test_steps_to_fraction_uses_a_three_evaluation_rolling_mean():
    t = [0, 1000, 2000, 3000, 4000, 5000]
    c = [0.0, 60.0, 30.0, 90.0, 30.0, 90.0]
    # Rolling means of three from the third evaluation on: 30, 60, 50, 70. The single 60 at 1000 does not count;
    # 50 % and 60 % are first reached at 3000 ((60 + 30 + 90) / 3 = 60), 65 % at 5000.
    assert steps_to_fraction(t, c, 50.0, budget=10_000) == (3000.0, False)
    assert steps_to_fraction(t, c, 60.0, budget=10_000) == (3000.0, False)
    assert steps_to_fraction(t, c, 65.0, budget=10_000) == (5000.0, False)
    # 80 % never: counted at the budget and flagged censored.
    assert steps_to_fraction(t, c, 80.0, budget=10_000) == (10_000.0, True)
    # A single evaluation (window 1) would have counted the 60 at 1000.
    assert steps_to_fraction(t, c, 50.0, budget=10_000, window=1) == (1000.0, False)
    # Fewer than three evaluations, or no capture at all (no bound): never reached.
    assert steps_to_fraction(t[:2], c[:2], 0.0, budget=500) == (500.0, True)
    assert steps_to_fraction(t, [math.nan] * 6, 0.0, budget=500) == (500.0, True)
    with pytest.raises(ValueError, match="equal length"):
        steps_to_fraction(t, c[:3], 50.0, budget=1)
    with pytest.raises(ValueError, match="window"):
        steps_to_fraction(t, c, 50.0, budget=1, window=0)


def test_sample_efficiency_reports_each_level_with_its_censoring():
    curve = pd.DataFrame({"timesteps": [0, 1000, 2000, 3000], "eval_capture_pct": [0.0, 50.0, 70.0, 90.0]})
    # rolling means 40 at 2000 and 70 at 3000: 50 % at 3000, 80 % never
    assert sample_efficiency(curve, budget=4000) == {"steps_to_50": 3000.0, "steps_to_50_censored": False,
                                                     "steps_to_80": 4000.0, "steps_to_80_censored": True}


def test_sample_efficiency_counts_only_checkpoint_candidates():
    # The untrained step-0 and learning_starts evaluations do not count, however they scored.
    curve = pd.DataFrame({"timesteps": [0, 1000, 2000, 3000, 4000, 5000],
                          "eval_capture_pct": [90.0, 90.0, 40.0, 50.0, 60.0, 90.0],
                          "candidate": [False, False, True, True, True, True]})
    # candidates' rolling means: 50 at 4000, 66.7 at 5000
    assert sample_efficiency(curve, budget=6000) == {"steps_to_50": 4000.0, "steps_to_50_censored": False,
                                                     "steps_to_80": 6000.0, "steps_to_80_censored": True}
    none = curve.assign(candidate=False)
    assert sample_efficiency(none, budget=6000)["steps_to_50"] == 6000.0


def test_the_longer_budget_profiles_train_the_default_profiles_agents(tmp_path):
    """`curve` and `full` copy the default's agent tables: their base rows the default has must be its very trainings
    (so a curve run finds the default run's 10 000-step policies), and their budget aliases differ in steps only."""
    from benchmark.experiment import load_experiment
    from benchmark.plan import plan_trainings
    from benchmark.plant import PlantParameters
    from benchmark.store import Store

    store, params = Store(tmp_path / "s.db"), PlantParameters()
    default = plan_trainings(load_experiment("default"), params, store)
    for profile in ("curve", "full"):
        other = plan_trainings(load_experiment(profile), params, store)
        for key in set(default) & set(other):
            assert other[key].training_hash == default[key].training_hash, (profile, key)
        bases = sorted({name for name, _ in other if not re.search(r"_\d+k$", name)}, key=len, reverse=True)
        for (name, seed), cell in other.items():
            base = next(b for b in bases if name.startswith(b))
            assert cell.options == other[(base, seed)].options, (profile, name)
