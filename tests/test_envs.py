"""RL environments over the suite's plant: gymnasium and SB3 checks, observations, action maps, and
episodes that equal the benchmark's own."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agents import actions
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
from agents.rewards import day_inventory_value, trajectory_rewards
from baselines.lmpc import LmpcOptions, product_range
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.controller import Action, Observation
from benchmark.episode import initial_state, run_episode, step_cost
from benchmark.plant import PlantError, economic_steady_state
from benchmark.scenarios import MARKETS, get_set, load_market_scenarios

TOLERANCE = 34_560.0  # the economic reward's terminal tolerance [mol]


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
