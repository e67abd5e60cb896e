"""RL agents: environments and observations, action maps, validation days and scores, SB3 hyperparameters,
training with learning curves and checkpoints, sample efficiency, trained policies as controllers.

Rewards are tested in tests/test_rewards.py. Trainings here are a few hundred steps on one validation day, with
references computed without the eNMPC bound into a temporary cache (never the repository's results/).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import warnings
from datetime import date, timedelta

import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agents import actions, sb3, training, validation
from agents.actions import DirectActionMap, LmpcActionMap
from agents.envs import day_context, make_env
from agents.observations import (
    SUITE_OBS_LIMIT,
    EnvOptions,
    ObservationEncoder,
    encode_observation,
    hourly_prices,
    squash_prices,
    suite_observation,
)
from agents.policy import PolicyController, deterministic_action
from agents.rewards import EconomicReward, SeedReward, day_inventory_value, reward_from_options, trajectory_rewards
from agents.sample_efficiency import sample_efficiency, steps_to_fraction
from agents.training import (
    selection_score,
    train,
    training_scenarios,
    validation_scenarios,
)
from baselines.lmpc import LmpcOptions, product_range
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.controller import Action, ControllerConfig, Observation, make_controller
from benchmark.episode import initial_state, run_episode, score_episode, step_cost
from benchmark.plant import PlantError, economic_steady_state, evaluate_outputs
from benchmark.scenarios import MARKETS, Scenario, get_set, load_market_scenarios
from benchmark.store import Store
from benchmark.training import TrainingRecord

TOLERANCE = 34_560.0  # the economic reward's terminal tolerance [mol]


@pytest.fixture(scope="module")
def day():
    return validation_scenarios()[0]


@pytest.fixture(scope="module")
def train_days():
    return training_scenarios()[:30]


@pytest.fixture(scope="module")
def references(params, day):
    return validation.day_references(params, [day], bound=False)


def _short(agent="direct_rl", steps=200, eval_every=50, learning_starts=100, **kwargs):
    """Keyword arguments of a short training: one validation day, no eNMPC bound."""
    algo_kwargs = {"learning_starts": learning_starts} if learning_starts is not None else None
    return {"agent": agent, "steps": steps, "eval_every": eval_every, "algo_kwargs": algo_kwargs, "bound": False,
            "progress": False, **kwargs}


@pytest.fixture(scope="module")
def direct_run(day, train_days, references):
    return train(**_short(), seed=0, train_scenarios=train_days, eval_scenarios=[day], references=references)


# --------------------------------------------------------------------------------------------- environments


def _quiet_check(env) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*render.*")
        gym_check_env(env)
        sb3_check_env(env)


@pytest.mark.parametrize("options", [{}, {"observation": "seed", "action": "seed"}, {"price_hours": 24}])
def test_direct_env_passes_gymnasium_and_sb3_checks(params, day, options):
    _quiet_check(make_env("direct_rl", params, [day], options=options))


def test_rl_lmpc_env_passes_gymnasium_and_sb3_checks(params, day):
    _quiet_check(make_env("rl_lmpc", params, [day]))


def test_observation_sizes_follow_the_options(params, day):
    # plant 4 + prices + time (+ sump, tank deviation, price now and to the day's end, previous actions for
    # the suite's)
    assert make_env("direct_rl", params, [day]).observation_space.shape == (4 + 12 + 3 + 2 + 4,)
    assert make_env("direct_rl", params, [day], options={"price_hours": 24}).observation_space.shape == (37,)
    assert make_env("direct_rl", params, [day], options={"price_context": False}).observation_space.shape == (23,)
    assert make_env("direct_rl", params, [day], options={"observation": "seed"}).observation_space.shape == (17,)
    env = make_env("direct_rl", params, [day])
    assert env.observation_space.high.max() == SUITE_OBS_LIMIT == 5.0
    assert make_env("direct_rl", params, [day], options={"observation": "seed"}).observation_space.high.max() == 100
    assert len(ObservationEncoder(EnvOptions(price_hours=6), 1).names) == 4 + 6 + 3 + 2 + 1


def test_env_options_reject_bad_values():
    with pytest.raises(ValueError, match="unknown observation 'pixels'; valid: suite, seed"):
        EnvOptions(observation="pixels")
    with pytest.raises(ValueError, match="unknown action 'raw'; valid: centred, seed"):
        EnvOptions(action="raw")
    for hours in (0, 25, 12.0):
        with pytest.raises(ValueError, match="price_hours"):
            EnvOptions(price_hours=hours)
    with pytest.raises(ValueError, match="seed observation has 12 price hours"):
        EnvOptions(observation="seed", price_hours=24)
    with pytest.raises(ValueError, match="price_context must be true or false"):
        EnvOptions(price_context="yes")
    with pytest.raises(ValueError, match=r"unknown observation/action option\(s\) \['hours'\]"):
        EnvOptions.from_mapping({"hours": 24})
    assert EnvOptions.from_mapping(None) == EnvOptions() == EnvOptions.from_mapping({})
    assert EnvOptions.from_mapping({"action": "seed"}).record() == {"observation": "suite", "price_hours": 12,
                                                                     "action": "seed", "action_scale": 1.0,
                                                                     "price_context": True}
    with pytest.raises(ValueError, match="action_scale"):
        EnvOptions(action_scale=0.0)
    with pytest.raises(ValueError, match="centred actions only"):
        EnvOptions(action="seed", action_scale=0.5)


def test_make_env_rejects_unknown_agents_and_empty_days(params):
    with pytest.raises(ValueError, match="direct_rl, rl_lmpc"):
        make_env("mpc_rl", params)
    with pytest.raises(ValueError, match="at least one scenario"):
        make_env("direct_rl", params, [])


# --------------------------------------------------------------------------------------------- observations


def test_seed_observation_scaling_and_prices(day):
    outputs = {"impurity_ppm": 1500.0, "dt_irc_k": 2.0, "n_tank_mol": 2_160_000.0, "f_tank_mol_s": -5.0}
    obs = encode_observation(outputs, day.forecast(10, 48), 10 * 900.0)
    assert obs.dtype == np.float32 and obs.shape == (17,)
    # impurity on its upper bound, ΔT_IRC on its lower, tank mid-range, tank flow −5 of ±10 mol/s
    assert obs[:4] == pytest.approx([1.0, -1.0, 0.0, -0.5])
    assert obs[4:16] == pytest.approx((day.observation_prices(10) - 100.0) / 100.0, abs=1e-6)
    assert obs[16] == pytest.approx(2.5 / 12.0 - 1.0)
    assert encode_observation({**outputs, "f_tank_mol_s": 1e6}, day.forecast(10, 48), 0.0)[3] == 100.0  # clipped


def test_suite_observation_scaling_by_hand():
    outputs = {"impurity_ppm": 1500.0, "dt_irc_k": 2.0, "n_tank_mol": 2_160_000.0, "f_tank_mol_s": -5.0,
               "sump_holdup_mol": 15_000.0}
    forecast = np.full(48, 200.0)
    obs = suite_observation(outputs, forecast, 10 * 900.0, np.array([0.5, -0.25]), price_hours=12)
    assert obs.shape == (4 + 12 + 3 + 2 + 2,)
    assert obs[:4] == pytest.approx([1.0, -1.0, 0.0, -0.5])
    assert obs[4:16] == pytest.approx(np.full(12, math.asinh(1.0)))  # (200 − 100) / 100 = 1
    assert obs[16] == pytest.approx(2.5 / 12.0 - 1.0)
    assert obs[17] == pytest.approx(1.0)  # sump on its upper bound (5 000 .. 15 000 mol)
    assert obs[18] == pytest.approx(math.asinh((2_160_000.0 - 1_728_000.0) / TOLERANCE))  # asinh(12.5)
    assert obs[19:21] == pytest.approx([math.asinh(1.0)] * 2)  # price now and to the day's end: 200 /MWh
    assert obs[21:] == pytest.approx([0.5, -0.25])
    # Two intervals before the day's end the mean to the day's end is over this and the next price only:
    # (300 + 100) / 2 = 200 /MWh, whatever the look-ahead beyond the day holds (−500 /MWh here).
    ending = np.concatenate([[300.0, 100.0], np.full(48, -500.0)])
    obs = suite_observation(outputs, ending, 94 * 900.0, np.array([0.0]), price_hours=12)
    assert obs[19:21] == pytest.approx([math.asinh(2.0), math.asinh(1.0)])
    assert suite_observation(outputs, forecast, 0.0, np.array([0.0]), with_price_context=False).shape == (20,)


def test_hourly_prices_average_quarters_and_repeat_the_last_forecast_value(day):
    assert np.allclose(hourly_prices(day.forecast(0, 144)), day.forecast(0, 48).reshape(12, 4).mean(axis=1))
    assert np.allclose(hourly_prices(day.forecast(7, 137)), day.observation_prices(7))
    forecast = np.arange(49.0)  # what is left of the look-ahead at the last step
    expected = np.concatenate([np.arange(12) * 4 + 1.5, np.full(12, 48.0)])  # mean of 4h..4h+3, then 48 repeated
    assert np.array_equal(hourly_prices(forecast, 24), expected)
    with pytest.raises(ValueError, match="48 quarter hours"):
        hourly_prices(np.arange(47.0), 12)


def test_squashed_prices_match_the_documented_values():
    # asinh((p − 100) / 100): 0 and 200 /MWh at ∓asinh(1) = ∓0.8814, the −700 / 4 900 crisis day within ±5
    assert squash_prices([0.0, 100.0, 200.0]) == pytest.approx([-0.881373587, 0.0, 0.881373587])
    assert squash_prices([-700.0, 4_900.0]) == pytest.approx([math.asinh(-8.0), math.asinh(48.0)])
    assert np.all(np.abs(squash_prices([-700.0, 4_900.0])) < 5.0)


def test_suite_price_components_stay_within_5_on_every_bundled_day():
    """Over all bundled days of every market (training and test), at the start, middle and end of the day."""
    worst, n_days = 0.0, 0
    for market in MARKETS:
        days = load_market_scenarios(market)
        n_days += len(days)
        for step in (0, 48, 95):
            forecasts = np.stack([d.forecast(step, 144 - step) for d in days])  # perfect: the actual prices
            for hours in (12, 24):
                quarters = hours * 4
                padded = np.concatenate([forecasts, np.repeat(forecasts[:, -1:], 96, axis=1)], axis=1)[:, :quarters]
                vectorised = squash_prices(padded.reshape(len(days), hours, 4).mean(axis=2))
                # the vectorised values are those of the observation's own function, on a sample of days
                for i in range(0, len(days), 97):
                    assert vectorised[i] == pytest.approx(squash_prices(hourly_prices(forecasts[i], hours)))
                worst = max(worst, float(np.abs(vectorised).max()))
            # the price-context values: a quarter hour's price and the mean to the day's end
            worst = max(worst, float(np.abs(squash_prices(forecasts[:, : 96 - step])).max()))
    assert n_days > 2_000
    assert worst <= 5.0
    assert worst > 2.0  # the crisis and scarcity days are in there: a real test of the range


def test_encoder_output_always_lies_within_the_suite_limit(params, day):
    state, inputs = initial_state(params, day)
    extreme = {"impurity_ppm": 1e7, "dt_irc_k": -1e3, "n_tank_mol": 1e10, "f_tank_mol_s": -1e5,
               "sump_holdup_mol": 1e9, "xi_liq": 0.0, "product_mol_s": 0.0}
    for outputs, price, previous in ((extreme, 1e8, 7.0), ({**extreme, "n_tank_mol": -1e10}, -1e8, -7.0)):
        observation = Observation(3, 2700.0, outputs, state, inputs, np.full(141, price))
        for options, n in ((EnvOptions(), 4), (EnvOptions(price_hours=24), 1)):
            x = ObservationEncoder(options, n)(observation, np.full(n, previous))
            assert x.dtype == np.float32 and x.shape == (4 + options.price_hours + 3 + 2 + n,)
            assert np.all(np.abs(x) <= SUITE_OBS_LIMIT)
            assert np.sum(np.abs(x) == SUITE_OBS_LIMIT) >= 4  # the extremes are clipped, not wrapped
    # ... and on a random policy's episode every observation is inside the observation space.
    env = make_env("direct_rl", params, [day])
    obs, _ = env.reset(seed=0, options={"scenario": day})
    env.action_space.seed(0)
    observations, done = [obs], False
    while not done:
        obs, _, done, _, _ = env.step(env.action_space.sample())
        observations.append(obs)
    assert all(env.observation_space.contains(o) for o in observations)
    assert observations[-1][16] == pytest.approx(1.0)  # time of day at 24 h in the terminal observation


def test_env_observes_the_day_it_plays(params, day):
    env = make_env("direct_rl", params, [day])
    obs, info = env.reset(options={"scenario": day})
    assert info == {"scenario": day.name}
    # Starting at the economic steady state with the target tank: no tank deviation, no previous action.
    assert obs[18] == pytest.approx(0.0, abs=1e-6) and np.all(obs[21:] == 0.0)
    assert obs[16] == -1.0
    assert obs[4:16] == pytest.approx(np.arcsinh((day.observation_prices(0) - 100.0) / 100.0), abs=1e-6)
    assert obs[19:21] == pytest.approx(squash_prices([day.prices[0], np.mean(day.prices)]), abs=1e-6)
    action = np.array([0.5, -2.0, 0.25, 1.0], np.float32)
    obs, *_ = env.step(action)
    assert obs[21:] == pytest.approx([0.5, -1.0, 0.25, 1.0])  # the previous action, clipped as applied
    assert obs[19:21] == pytest.approx(squash_prices([day.prices[1], np.mean(day.prices[1:])]), abs=1e-6)
    assert obs[4:16] == pytest.approx(np.arcsinh((day.observation_prices(1) - 100.0) / 100.0), abs=1e-6)


# --------------------------------------------------------------------------------------------- action maps


def test_centred_direct_action_map(params, day):
    lower, upper = params.bounds.as_arrays()
    amap = DirectActionMap(params)
    amap.reset(day)
    economic = np.clip(economic_steady_state(params, None, day.demand_mol_s, day.initial_tank_mol).inputs,
                       lower, upper)
    assert np.allclose(amap(np.zeros(4, np.float32), None).inputs, economic, rtol=0, atol=1e-12)
    assert np.array_equal(amap(-np.ones(4, np.float32), None).inputs, lower)
    assert np.array_equal(amap(np.ones(4, np.float32), None).inputs, upper)
    assert np.array_equal(amap(np.array([-7.0, 3.0, -1.5, 2.0]), None).inputs, [lower[0], upper[1], lower[2], upper[3]])
    half = amap(np.full(4, 0.5), None).inputs
    assert half == pytest.approx(economic + 0.5 * (upper - economic))
    assert amap(np.full(4, -0.5), None).inputs == pytest.approx(economic - 0.5 * (economic - lower))
    # A residual map: ±1 reaches a quarter of the way to the bounds.
    residual = actions.make_action_map("direct_rl", params, None, {"action_scale": 0.25})
    residual.reset(day)
    assert residual(np.ones(4), None).inputs == pytest.approx(economic + 0.25 * (upper - economic))
    assert residual(-np.ones(4), None).inputs == pytest.approx(economic - 0.25 * (economic - lower))


def test_seed_direct_action_map_hits_bounds_exactly_and_clips(params):
    lower, upper = params.bounds.as_arrays()
    amap = DirectActionMap(params, "seed")
    assert np.array_equal(amap(-np.ones(4, np.float32), None).inputs, lower)
    assert np.array_equal(amap(np.ones(4, np.float32), None).inputs, upper)
    assert np.array_equal(amap(np.array([-7.0, 3.0, -1.5, 2.0]), None).inputs, [lower[0], upper[1], lower[2], upper[3]])
    assert np.allclose(amap(np.zeros(4), None).inputs, (lower + upper) / 2)


def test_lmpc_action_maps_span_the_product_range(params, day):
    lo, hi = product_range(params)
    centred = LmpcActionMap(params)
    centred.reset(day)
    assert centred.setpoint(np.array([0.0])) == pytest.approx(day.demand_mol_s)
    assert centred.setpoint(np.array([-1.0], np.float32)) == lo
    assert centred.setpoint(np.array([1.0], np.float32)) == hi
    assert centred.setpoint(np.array([5.0])) == hi and centred.setpoint(np.array([-5.0])) == lo
    assert centred.setpoint(np.array([0.5])) == pytest.approx(day.demand_mol_s + 0.5 * (hi - day.demand_mol_s))
    seed = LmpcActionMap(params, kind="seed")
    assert seed.setpoint(np.array([-1.0])) == lo and seed.setpoint(np.array([1.0])) == hi
    assert seed.setpoint(np.array([0.0])) == pytest.approx((lo + hi) / 2)
    assert LmpcActionMap(params, {"horizon": 8}).options == LmpcOptions(horizon=8)


def test_zero_action_plays_the_economic_steady_state(params, day):
    """Centred action 0 is the reference itself: no saving, no penalty, the tank stays on target."""
    env = make_env("direct_rl", params, [day])
    env.reset(options={"scenario": day})
    rewards, done = [], False
    while not done:
        _, reward, done, _, info = env.step(np.zeros(4, np.float32))
        rewards.append(reward)
        assert sum(info["path_penalties"].values()) == 0.0
    assert np.abs(rewards).max() < 1e-4
    assert info["outputs"]["n_tank_mol"] == pytest.approx(TERMINAL_TANK_MOL, abs=1.0)


# --------------------------------------------------------------------------------------------- episodes


class _Replay:
    """Plays a fixed list of agent actions through the env's direct action map, as a benchmark controller."""

    name = "replay"

    def __init__(self, params, actions, kind="centred"):
        self.params, self.actions, self.kind = params, actions, kind

    def reset(self, scenario):
        self.k, self.map = 0, DirectActionMap(self.params, self.kind)
        self.map.reset(scenario)

    def act(self, observation):
        inputs = self.map(self.actions[self.k], observation).inputs
        self.k += 1
        return Action(inputs=inputs)


def test_env_day_equals_the_benchmark_episode(params, day):
    """The env's plant, cost and reward are the episode loop's: the same actions give the same trajectory."""
    actions = np.random.default_rng(3).uniform(-0.4, 0.4, (96, 4)).astype(np.float32)
    trajectory = run_episode(_Replay(params, actions), day, params).trajectory
    env = make_env("direct_rl", params, [day])
    env.reset(options={"scenario": day})
    assert env.day == day_context(params, day)
    p_ref = economic_steady_state(params, None, day.demand_mol_s, day.initial_tank_mol).p_net_w
    costs, tanks, terminal, rewards, done = [], [], [], [], False
    for k, action in enumerate(actions):
        assert not done
        _, reward, done, truncated, info = env.step(action)
        assert info["step"] == k and not truncated and not info["plant_failed"]
        costs.append(info["cost"])
        tanks.append(info["outputs"]["n_tank_mol"])
        terminal.append(info["terminal_penalty"])
        rewards.append(reward)
        price = day.prices[k]
        assert info["cost"] == pytest.approx(step_cost(price, info["p_net_w"], 900.0), rel=1e-12)
        assert info["economic"] == pytest.approx(price * (p_ref - info["p_net_w"]) * 900.0 / 3.6e9, rel=1e-9,
                                                 abs=1e-12)
        assert all(0.0 <= v <= 50.0 for v in info["path_penalties"].values())
        total = info["economic"] - sum(info["path_penalties"].values()) - info["terminal_penalty"] + info["shaping"]
        assert reward == pytest.approx(0.1 * total, rel=1e-12, abs=1e-12)
    assert done and len(costs) == 96
    assert np.allclose(costs, trajectory["step_cost"], rtol=1e-9)
    assert np.allclose(tanks, trajectory["n_tank_mol"], rtol=1e-12)
    assert all(t == 0.0 for t in terminal[:-1]) and terminal[-1] != 0.0  # the terminal term on the last step only
    # The trajectory's rewards as `trajectory_rewards` computes them are the env's.
    assert trajectory_rewards(trajectory, env.reward, env.day, day.initial_tank_mol) == pytest.approx(
        rewards, rel=1e-9, abs=1e-12)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(actions[0])


def test_plant_failure_ends_the_episode_with_the_bounded_penalty(params, day, monkeypatch):
    start = dataclasses.replace(day, initial_tank_mol=TERMINAL_TANK_MOL + 72_000.0)

    def fail(*args, **kwargs):
        raise PlantError("integrator failed")

    env = make_env("direct_rl", params, [start])
    env.reset(options={"scenario": start})
    monkeypatch.setattr(env.stepper, "step", fail)
    obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert terminated and not truncated and info["plant_failed"] and "integrator failed" in info["error"]
    # 0.1 · (−1000 − Φ(s_0)) with Φ(s_0) = value(72 000 mol) − 20 · (72 000 / 34 560)²: bounded, whatever the
    # 96 steps left
    value = day_inventory_value(TERMINAL_TANK_MOL + 72_000.0, env.day)
    assert reward == pytest.approx(0.1 * (-1000.0 - value + 20.0 * (72_000.0 / TOLERANCE) ** 2), rel=1e-9)
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, np.float32))
    # The seed reward charges every interval left: one played, the failed one and 94 more.
    seed_env = make_env("direct_rl", params, [day], reward={"kind": "seed"})
    seed_env.reset(options={"scenario": day})
    seed_env.step(np.zeros(4, np.float32))
    monkeypatch.setattr(seed_env.stepper, "step", fail)
    assert seed_env.step(np.zeros(4, np.float32))[1] == pytest.approx(-0.1 * 2000.0 * 95)


def test_reset_draws_training_days_reproducibly_or_plays_the_forced_one(params):
    days = get_set("train")[:20]
    env = make_env("direct_rl", params, days)
    first = [env.reset(seed=s)[1]["scenario"] for s in (1, 2, 3, 4, 5)]
    again = [env.reset(seed=s)[1]["scenario"] for s in (1, 2, 3, 4, 5)]
    assert first == again and len(set(first)) > 1
    forced = get_set("default")[0]
    assert env.reset(options={"scenario": forced})[1]["scenario"] == forced.name
    with pytest.raises(TypeError, match="Scenario"):
        env.reset(options={"scenario": forced.name})


def test_day_weights_decide_which_days_are_drawn(params):
    days = get_set("train")[:20]
    weights = np.zeros(20)
    weights[[3, 7]] = [1.0, 3.0]
    env = make_env("direct_rl", params, days, day_weights=weights)
    drawn = [env.reset(seed=s)[1]["scenario"] for s in range(40)]
    assert set(drawn) == {days[3].name, days[7].name}
    assert drawn.count(days[7].name) > drawn.count(days[3].name)
    for bad in (np.ones(19), -np.ones(20), np.zeros(20), np.full(20, np.nan)):
        with pytest.raises(ValueError, match="day_weights"):
            make_env("direct_rl", params, days, day_weights=bad)


# --------------------------------------------------------------------------------------------- validation days


def _synthetic_day(i: int, negative: bool) -> Scenario:
    """Day i of a synthetic period with daily spread 10·i, one negative quarter hour on a negative day."""
    prices = np.zeros(96)
    prices[40] = 10.0 * i - (1.0 if negative else 0.0)
    if negative:
        prices[10] = -1.0
    return Scenario("synthetic", date(2023, 1, 1) + timedelta(days=i), "EUR", prices, np.zeros(48), np.zeros(96))


def test_validation_days_stratify_a_synthetic_period_by_hand():
    negative = {2, 5, 8, 20, 23, 26}
    period = [_synthetic_day(i, i in negative) for i in range(30)]
    assert [d.daily_spread for d in period] == [10.0 * i for i in range(30)]
    # negative stratum [2, 5, 8, 20, 23, 26] by spread, quantiles 1/6, 3/6, 5/6 of 6: ranks 1, 3, 5 → 5, 20, 26;
    # volatile: the top third 20..29 less the picked 20, 26 is 8 days, quantiles 1/8 .. 7/8: 22, 24, 27, 29;
    # calm: the bottom third 0..9 less the picked 5 is 9 days, ranks ⌊1.5⌋, ⌊4.5⌋, ⌊7.5⌋ = 1, 4, 7 → 1, 4, 8.
    expected = [1, 4, 5, 8, 20, 22, 24, 26, 27, 29]
    assert [d.day for d in validation.validation_days(period)] == [period[i].day for i in expected]
    assert [d.day for d in validation.training_days(period)] == [d.day for d in period if
                                                                 (d.day - period[0].day).days not in expected]
    with pytest.raises(ValueError, match="negative days"):
        validation.validation_days([_synthetic_day(i, i in {2, 5}) for i in range(30)])


def test_validation_days_of_the_training_period():
    period = get_set("train")
    held_out = validation_scenarios()
    train_days = training_scenarios()
    names = [d.name for d in held_out]
    assert len(held_out) == 10 == len(set(names))
    assert [d.day for d in held_out] == sorted(d.day for d in held_out)
    assert not set(names) & {d.name for d in train_days}
    assert sorted(names + [d.name for d in train_days]) == sorted(d.name for d in period)
    assert not set(names) & {d.name for d in get_set("test")}  # the test period is never seen
    assert sum(d.negative_quarter_hours > 0 for d in held_out) >= 3
    spreads = sorted(d.daily_spread for d in period)
    third = len(period) // 3
    assert sum(d.daily_spread >= spreads[-third] for d in held_out) >= 4  # volatile: the top third
    assert sum(d.daily_spread <= spreads[third - 1] for d in held_out) >= 3  # calm: the bottom third
    weights = validation.day_weights(train_days)
    assert weights.shape == (len(train_days),) and np.all(weights > 0)
    assert weights.max() / weights.min() > 2  # the best days come up several times as often


def test_day_weights_are_shift_value_plus_its_mean():
    from benchmark.scenario_selection import shift_value

    days = [_synthetic_day(i, False) for i in range(5)]
    values = np.array([shift_value(d.prices) for d in days])
    assert values[0] == 0.0 and values[-1] > 0  # a flat day has nothing to shift
    assert validation.day_weights(days) == pytest.approx(values + values.mean())
    assert np.array_equal(validation.day_weights(days[:1]), np.ones(1))  # nothing to shift anywhere: uniform


# --------------------------------------------------------------------------------------------- validation scores


def test_day_references_are_the_scores_of_the_steady_state(params, day, references):
    ref = references[0]
    assert ref.scenario == day.name and ref.scenario_hash == day.content_hash and math.isnan(ref.bound_cost)
    steady = run_episode(make_controller(ControllerConfig("steady_state", params)), day, params).trajectory
    kpis = score_episode(steady, day, params)
    assert ref.reference_cost == pytest.approx(kpis["adjusted_cost"], rel=1e-12)
    assert ref.money_at_stake == pytest.approx(kpis["energy_mwh"] * kpis["mean_abs_price"], rel=1e-12)


def test_score_days_pools_savings_and_counts_a_failed_day_as_the_money_at_stake(params, day, references):
    ref = dataclasses.replace(references[0], bound_cost=references[0].reference_cost - 10.0)  # opportunity 10
    steady = make_controller(ControllerConfig("steady_state", params))
    score = validation.score_days(steady, params, [day], [ref], lambda trajectory, scenario: 1.5)
    # The reference controller against its own reference: nothing saved, no violation, on target.
    assert score.capture_pct == pytest.approx(0.0, abs=1e-9) and score.savings_pct == pytest.approx(0.0, abs=1e-9)
    assert score.cost == pytest.approx(ref.reference_cost) and score.violation_h == 0.0
    assert score.failed_days == 0 and score.return_ == 1.5
    assert score.terminal_dev_pct == pytest.approx(0.0, abs=1e-6)
    assert set(score.row()) >= {"eval_capture_pct", "eval_savings_pct", "eval_return", "eval_failed_days"}

    class Broken:
        name = "broken"

        def reset(self, scenario):
            pass

        def act(self, observation):
            raise RuntimeError("no policy")

    failed = validation.score_days(Broken(), params, [day, day], [ref, ref], lambda trajectory, scenario: -7.0)
    assert failed.failed_days == 2 and math.isnan(failed.cost)
    assert failed.return_ == -7.0  # a day that did not finish still has a return
    # −2 · stake saved of 2 · 10 opportunity; −2 · stake of 2 · stake at stake
    assert failed.capture_pct == pytest.approx(-100.0 * ref.money_at_stake / 10.0)
    assert failed.savings_pct == pytest.approx(-100.0)
    with pytest.raises(ValueError, match="does not belong"):
        validation.score_days(steady, params, [get_set("default")[0]], [ref])


def test_selection_score_ranks_by_capture_or_else_pooled_savings():
    assert selection_score({"eval_capture_pct": 40.0, "eval_savings_pct": 3.0}) == 40.0
    assert selection_score({"eval_capture_pct": math.nan, "eval_savings_pct": 3.0}) == 3.0
    assert selection_score({"eval_savings_pct": -2.0}) == -2.0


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
    again = train(**_short(), seed=0, train_scenarios=train_days, eval_scenarios=[day], references=references)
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
    result = train(**_short(steps=1, eval_every=1_000, algo_kwargs={"gamma": 0.95}), seed=0,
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
    result = train(**_short(steps=1_000, learning_starts=50), seed=0, train_scenarios=[day], eval_scenarios=[day],
                   references=references)
    assert result.interrupted and result.timesteps < 1_000
    assert list(result.curve["timesteps"]) == [0, 100]
    assert list(result.curve["candidate"]) == [False, True]
    assert result.best_timesteps == 100 and result.best_score == result.curve["eval_savings_pct"].iloc[1]
    assert result.best_policy[:2] == b"PK"


def test_a_stop_request_ends_training_even_when_a_solver_swallowed_the_ctrl_c(day, references):
    from benchmark.episode import STOP_REQUESTED

    STOP_REQUESTED.set()  # what the run's signal handler records before the solver eats the KeyboardInterrupt
    try:
        result = train(**_short(steps=1_000, learning_starts=50), seed=0, train_scenarios=[day],
                       eval_scenarios=[day], references=references)
    finally:
        STOP_REQUESTED.clear()
    assert result.interrupted and result.timesteps <= 1


def test_training_plays_its_episodes_with_one_blas_thread_and_restores_the_callers(day, references, monkeypatch):
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads() -> dict[str, int]:
        return {pool["filepath"]: pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}

    seen: list[dict[str, int]] = []
    make = training.make_env

    def recording_make_env(*args, **kwargs):
        seen.append(blas_threads())
        return make(*args, **kwargs)

    monkeypatch.setattr(training, "make_env", recording_make_env)
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        train(**_short(steps=2, eval_every=1_000, learning_starts=None), seed=0, train_scenarios=[day],
              eval_scenarios=[day], references=references)
        after = blas_threads()
    threaded = [path for path, n in before.items() if n == 2]  # (a single-threaded build stays at 1)
    assert threaded and seen and set(seen[0].values()) == {1}
    assert all(after[path] == 2 for path in threaded)


def test_an_agent_registered_under_another_name_trains_its_own_environment(params, day, references):
    from benchmark.experiment import TrainingSpec
    from benchmark.training import TrainingCell

    spec = TrainingSpec(steps=2, eval_every=1_000, bound=False, train_days=day.name, validation_days=day.name)
    cell = TrainingCell("rl_lmpc_50k", 0, spec, "economic", params, "agents.training:RL_LMPC_TRAINER",
                        references=tuple(references))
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
    result = train(**_short(steps=2, eval_every=1_000, learning_starts=None), seed=3, train_scenarios=[day],
                   eval_scenarios=[day], references=references, env_options=env_options, reward=reward)
    store, controller = _store_and_load(result, params, tmp_path, "direct_rl")
    assert controller.encoder.options == EnvOptions(**env_options)
    assert len(controller.encoder.names) == 17 and controller.action_map.kind == "seed"
    meta = store.trained_policy("test-direct_rl-3").meta
    assert reward_from_options(meta["config"]["reward"]) == SeedReward(terminal_weight=5_000.0)
    _replays_the_final_evaluation(controller, result, params, day)


def test_rl_lmpc_policy_replays_with_its_stored_options(params, day, references, tmp_path):
    result = train(**_short("rl_lmpc", steps=2, eval_every=1_000, learning_starts=None), seed=1,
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
    result = train(**_short("rl_lmpc", steps=150, eval_every=75, learning_starts=100), seed=1,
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


# --------------------------------------------------------------------------------------------- known bugs


def test_hyperparameter_tables_are_independent_of_the_models_built_from_them(params, day, monkeypatch):
    """Building a SAC model from its table must leave the TD3 table as documented (and TD3 buildable)."""
    from stable_baselines3 import SAC, TD3

    monkeypatch.setattr(sb3, "TUNED", copy.deepcopy(sb3.TUNED))  # keep the damage out of the other tests
    env = make_env("direct_rl", params, [day])
    SAC("MlpPolicy", env, device="cpu", **sb3.hyperparameters("SAC"))
    assert sb3.hyperparameters("TD3")["policy_kwargs"] == {"net_arch": [256, 256], "optimizer_kwargs": {"fused": True}}
    TD3("MlpPolicy", env, device="cpu", **sb3.hyperparameters("TD3"))
