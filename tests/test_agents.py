"""RL agents: the reward, both environments, training with learning curves and checkpoints, policy controllers."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agents import training
from agents.envs import (
    OBS_NAMES,
    DirectActionMap,
    DirectRlEnv,
    LmpcActionMap,
    RlLmpcEnv,
    encode_observation,
    hourly_prices,
    make_env,
)
from agents.rewards import (
    RewardConfig,
    economic_reward,
    failure_reward,
    path_penalties,
    step_reward,
    terminal_penalty,
    trajectory_return,
)
from agents.training import (
    iqm,
    iqm_ci,
    sample_efficiency,
    steps_to_fraction,
    train,
    validation_scenarios,
)
from baselines.lmpc import product_range
from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.controller import Action, ControllerConfig, make_controller
from benchmark.episode import run_episode, step_cost
from benchmark.plant import PlantError, PlantParameters
from benchmark.scenarios import get_set

TANK_RANGE = 3_456_000.0 - 864_000.0
INSIDE = {"impurity_ppm": 600.0, "dt_irc_k": 3.3, "n_tank_mol": 1.7e6, "sump_holdup_mol": 10_000.0}


@pytest.fixture(scope="module")
def day():
    return validation_scenarios()[0]


# --------------------------------------------------------------------------------------------- reward


def test_economic_term_is_minus_price_times_energy():
    # 80 EUR/MWh · (300 + 10 - 5) kW · 0.25 h = 6.1 EUR
    assert economic_reward(80.0, 300e3, 10e3, 5e3, 900.0) == pytest.approx(-6.1, rel=1e-12)
    # Negative prices pay for consumption.
    assert economic_reward(-20.0, 300e3, 0.0, 0.0, 900.0) == pytest.approx(1.5, rel=1e-12)


def test_path_penalties_match_hand_computation():
    outputs = {"impurity_ppm": 1800.0, "dt_irc_k": 1.5, "n_tank_mol": 2.0e6, "sump_holdup_mol": 16_000.0}
    pen = path_penalties(outputs, RewardConfig())
    # λ = 100 per constraint range: 300/1500 ppm, 0.5/3 K, inside, 1000/10000 mol.
    assert pen == pytest.approx({"impurity": 20.0, "dt_irc": 100.0 * 0.5 / 3.0, "tank": 0.0, "sump": 10.0})
    assert path_penalties(INSIDE, RewardConfig()) == {c.name: 0.0 for c in PATH_CONSTRAINTS}
    cfg = RewardConfig(path_weight=10.0, path_weights={"dt_irc": 300.0})
    pen = path_penalties(outputs, cfg)
    assert pen["dt_irc"] == pytest.approx(50.0) and pen["impurity"] == pytest.approx(2.0)


def test_terminal_penalty_is_zero_before_t_a_and_quadratic_after():
    cfg = RewardConfig(terminal_weight=10_000.0, terminal_start_h=20.0)
    tank = TERMINAL_TANK_MOL + 100_000.0
    assert terminal_penalty(tank, 19.75, cfg) == 0.0
    assert terminal_penalty(tank, 20.0, cfg) == 0.0  # active only for t > t_a
    expected = 10_000.0 * (100_000.0 / TANK_RANGE) ** 2
    assert terminal_penalty(tank, 20.25, cfg) == pytest.approx(expected, rel=1e-12)
    assert terminal_penalty(TERMINAL_TANK_MOL - 100_000.0, 24.0, cfg) == pytest.approx(expected, rel=1e-12)
    assert terminal_penalty(TERMINAL_TANK_MOL, 24.0, cfg) == 0.0


def test_step_reward_combines_and_scales_the_terms():
    cfg = RewardConfig(reward_scale=0.5)
    outputs = {**INSIDE, "dt_irc_k": 1.0, "n_tank_mol": TERMINAL_TANK_MOL + 50_000.0}
    powers = {"comp": 300e3, "liq": 0.0, "tur": 5e3}
    terms = step_reward(100.0, powers, outputs, 22.0, 900.0, cfg)
    economic = -100.0 * 295e3 * 900.0 / 3.6e9
    dt_pen = 100.0 * 1.0 / 3.0
    term_pen = 10_000.0 * (50_000.0 / TANK_RANGE) ** 2
    assert terms.economic == pytest.approx(economic)
    assert terms.cost == pytest.approx(-economic)
    assert terms.penalty == pytest.approx(dt_pen + term_pen)
    assert terms.total == pytest.approx(0.5 * (economic - dt_pen - term_pen))


def test_reward_config_rejects_bad_values():
    with pytest.raises(ValueError, match="unknown path constraint"):
        RewardConfig(path_weights={"purity": 1.0})
    with pytest.raises(ValueError, match="terminal_weight"):
        RewardConfig(terminal_weight=-1.0)
    with pytest.raises(ValueError, match="unknown reward option"):
        RewardConfig.from_dict({"lambda": 3.0})
    assert RewardConfig.from_dict({"terminal_start_h": 18.0}).terminal_start_h == 18.0
    assert failure_reward(10, RewardConfig()) == pytest.approx(-0.1 * 2000.0 * 10)


# --------------------------------------------------------------------------------------------- environments


def _quiet_check(env) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*render.*")
        gym_check_env(env)
        sb3_check_env(env)


def test_direct_env_passes_gymnasium_and_sb3_checks(params, day):
    _quiet_check(DirectRlEnv(params, [day]))


def test_rl_lmpc_env_passes_gymnasium_and_sb3_checks(params, day):
    _quiet_check(RlLmpcEnv(params, [day]))


def test_direct_action_map_hits_bounds_exactly_and_clips(params):
    lower, upper = params.bounds.as_arrays()
    amap = DirectActionMap(params)
    assert np.array_equal(amap(-np.ones(4, np.float32), None).inputs, lower)
    assert np.array_equal(amap(np.ones(4, np.float32), None).inputs, upper)
    assert np.array_equal(amap(np.array([-7.0, 3.0, -1.5, 2.0]), None).inputs, [lower[0], upper[1], lower[2], upper[3]])
    assert np.allclose(amap(np.zeros(4), None).inputs, (lower + upper) / 2)


def test_lmpc_action_map_spans_the_product_range(params):
    amap = LmpcActionMap(params)
    lo, hi = product_range(params)
    assert amap.setpoint(np.array([-1.0], np.float32)) == lo
    assert amap.setpoint(np.array([1.0], np.float32)) == hi
    assert amap.setpoint(np.array([5.0])) == hi and amap.setpoint(np.array([-5.0])) == lo
    assert amap.setpoint(np.array([0.0])) == pytest.approx((lo + hi) / 2)


def test_observation_scaling_and_prices(day):
    outputs = {"impurity_ppm": 1500.0, "dt_irc_k": 2.0, "n_tank_mol": 2_160_000.0, "f_tank_mol_s": -5.0}
    obs = encode_observation(outputs, day.forecast(10, 48), 10 * 900.0)
    assert obs.dtype == np.float32 and obs.shape == (len(OBS_NAMES),) == (17,)
    assert obs[:4] == pytest.approx([1.0, -1.0, 0.0, -0.5])
    assert obs[4:16] == pytest.approx((day.observation_prices(10) - 100.0) / 100.0, abs=1e-6)
    assert obs[16] == pytest.approx(2.5 / 12.0 - 1.0)
    assert np.allclose(hourly_prices(day.forecast(0, 144)), day.forecast(0, 48).reshape(12, 4).mean(axis=1))


def test_reset_draws_training_days_reproducibly_or_plays_the_forced_one(params):
    days = get_set("train")[:20]
    env = DirectRlEnv(params, days)
    first = [env.reset(seed=s)[1]["scenario"] for s in (1, 2, 3)]
    again = [env.reset(seed=s)[1]["scenario"] for s in (1, 2, 3)]
    assert first == again and len(set(first)) > 1
    forced = get_set("default")[0]
    assert env.reset(options={"scenario": forced})[1]["scenario"] == forced.name


def test_env_day_equals_the_benchmark_episode(params, day):
    """The env's plant, cost and reward are the episode loop's: same inputs give the same trajectory."""
    inputs = np.array([45.0, 0.02, 0.525, 1.2])
    lower, upper = params.bounds.as_arrays()
    action = 2 * (inputs - lower) / (upper - lower) - 1

    class Constant:
        name = "constant"

        def reset(self, scenario):
            pass

        def act(self, observation):
            return Action(inputs=DirectActionMap(params)(action, observation).inputs)

    traj = run_episode(Constant(), day, params).trajectory
    env = DirectRlEnv(params, [day])
    env.reset(options={"scenario": day})
    costs, tanks, terminal, rewards, done = [], [], [], [], False
    while not done:
        _, reward, done, _, info = env.step(action)
        costs.append(info["cost"])
        tanks.append(info["outputs"]["n_tank_mol"])
        terminal.append(info["terminal_penalty"])
        rewards.append(reward)
        assert info["cost"] == pytest.approx(step_cost(day.prices[info["step"]], info["p_net_w"], 900.0))
        penalty = sum(info["path_penalties"].values()) + info["terminal_penalty"]
        assert reward == pytest.approx(0.1 * (-info["cost"] - penalty), rel=1e-12)
    assert len(costs) == 96
    assert trajectory_return(traj, env.reward_config) == pytest.approx(sum(rewards), rel=1e-9)
    assert np.allclose(costs, traj["step_cost"], rtol=1e-9)
    assert np.allclose(tanks, traj["n_tank_mol"], rtol=1e-12)
    # More air than nominal fills the tank, so the terminal penalty applies after 20 h, and only then.
    assert tanks[-1] > TERMINAL_TANK_MOL + 50_000
    assert np.all(np.asarray(terminal[:80]) == 0.0) and np.all(np.asarray(terminal[80:]) > 0)


def test_plant_failure_ends_the_episode_with_the_stated_penalty(params, day, monkeypatch):
    env = DirectRlEnv(params, [day])
    env.reset(options={"scenario": day})
    env.step(np.zeros(4, np.float32))

    def fail(*args, **kwargs):
        raise PlantError("integrator failed")

    monkeypatch.setattr(env.stepper, "step", fail)
    obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert terminated and not truncated and info["plant_failed"] and "integrator failed" in info["error"]
    assert reward == pytest.approx(failure_reward(95, env.reward_config))
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, np.float32))


def test_make_env_rejects_unknown_agents(params):
    with pytest.raises(ValueError, match="direct_rl, rl_lmpc"):
        make_env("mpc_rl", params)


# --------------------------------------------------------------------------------------------- training


@pytest.fixture(scope="module")
def direct_run(day):
    return train("direct_rl", "DDPG", steps=200, seed=0, train_scenarios=get_set("train")[:30],
                 eval_scenarios=[day], eval_every=100, progress=False)


def test_short_direct_training_gives_a_curve_and_a_checkpoint(direct_run, day):
    curve = direct_run.curve
    assert list(curve["timesteps"]) == [0, 100, 200]
    assert {"eval_return", "eval_cost", "eval_violation", "eval_terminal_dev_mol"} <= set(curve.columns)
    assert np.all(np.isfinite(curve["eval_return"])) and np.all(curve["eval_cost"] > 0)
    assert direct_run.best_return == curve["eval_return"].max()
    assert direct_run.best_timesteps in set(curve["timesteps"])
    assert direct_run.best_policy[:2] == b"PK" and not direct_run.interrupted  # an SB3 zip
    assert direct_run.timesteps == 200
    # The curve's last point is the final policy itself (after its last gradient step).
    final = training.evaluate(training.deterministic_predict(training.load_model(direct_run.final_policy, "DDPG")),
                              DirectRlEnv(PlantParameters(), [day]), [day])
    assert final.eval_return == curve["eval_return"].iloc[-1]


def test_same_seed_gives_the_same_curve(direct_run, day):
    again = train("direct_rl", "DDPG", steps=200, seed=0, train_scenarios=get_set("train")[:30],
                  eval_scenarios=[day], eval_every=100, progress=False)
    cols = [c for c in direct_run.curve.columns if not c.endswith("time_s")]
    pd.testing.assert_frame_equal(again.curve[cols], direct_run.curve[cols], check_exact=True)
    # The policy changed during learning (not a trivially constant curve).
    assert direct_run.curve["eval_return"].nunique() > 1


def test_short_rl_lmpc_training_and_its_policy_as_a_controller(params, day, tmp_path):
    result = train("rl_lmpc", steps=200, seed=1, train_scenarios=get_set("train")[:30], eval_scenarios=[day],
                   eval_every=100, progress=False)
    assert list(result.curve["timesteps"]) == [0, 100, 200]
    assert result.curve["eval_violation"].max() < 1.0  # the LMPC keeps the plant near its constraints
    path = tmp_path / "rl_lmpc.zip"
    path.write_bytes(result.best_policy)
    controller = make_controller(ControllerConfig("rl_lmpc", params, {"policy_path": str(path)}, seed=1))
    episode = run_episode(controller, day, params)
    assert episode.status == "ok", episode.error
    assert len(episode.trajectory) == 96 and not episode.trajectory["solver_failed"].any()
    stats = controller.act(_observation_of(params, day)).stats
    lo, hi = product_range(params)
    assert stats["inference_time_s"] > 0 and stats["lmpc_solve_time_s"] > 0
    assert lo <= stats["product_setpoint_mol_s"] <= hi


def test_direct_policy_controller_plays_a_day_like_the_env(params, direct_run, day, tmp_path):
    path = tmp_path / "direct.zip"
    path.write_bytes(direct_run.best_policy)
    controller = make_controller(ControllerConfig("direct_rl", params, {"policy_path": str(path)}))
    episode = run_episode(controller, day, params)
    assert episode.status == "ok", episode.error
    # The controller sees the env's observation and applies the env's action map: same day, same cost.
    model = training.load_model(direct_run.best_policy, "DDPG")
    env = DirectRlEnv(params, [day])
    evaluation = training.evaluate(training.deterministic_predict(model), env, [day])
    assert episode.trajectory["step_cost"].sum() == pytest.approx(evaluation.eval_cost, rel=1e-9)
    action = controller.act(_observation_of(params, day))
    assert 0 < action.stats["inference_time_s"] < 0.1


def _observation_of(params, day):
    from benchmark.controller import Observation
    from benchmark.episode import initial_state
    from benchmark.plant import evaluate_outputs

    state, inputs = initial_state(params, day)
    return Observation(0, 0.0, evaluate_outputs(params, state, inputs), state, inputs, day.forecast(0, 144))


def test_policies_round_trip_through_the_store(params, direct_run, day, tmp_path):
    from benchmark.store import Store

    store = Store(tmp_path / "results.db")
    config = ControllerConfig("direct_rl", params, {}, seed=0, store_path=str(store.path), run_id="r1")
    with pytest.raises(LookupError, match="no trained direct_rl policy for seed 0 in run 'r1'"):
        make_controller(config)
    training.save_to_store(store, "r1", direct_run)
    assert len(store.learning_curves("r1")) == 3
    controller = make_controller(config)
    assert controller.act(_observation_of(params, day)).inputs.shape == (4,)
    path = tmp_path / "direct.zip"
    path.write_bytes(direct_run.best_policy)
    with pytest.raises(ValueError, match="other agent"):  # a 4-action policy cannot drive the LMPC
        make_controller(ControllerConfig("rl_lmpc", params, {"policy_path": str(path)}))


def test_ctrl_c_keeps_the_best_checkpoint(day, monkeypatch):
    original = training._EvalCallback._on_step

    def interrupt_at_150(self):
        if self.model.num_timesteps == 150:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(training._EvalCallback, "_on_step", interrupt_at_150)
    result = train("direct_rl", steps=1_000, seed=0, train_scenarios=[day], eval_scenarios=[day],
                   eval_every=100, progress=False)
    assert result.interrupted and result.timesteps < 1_000
    assert list(result.curve["timesteps"]) == [0, 100]
    assert result.best_policy[:2] == b"PK"


def test_unknown_algorithm_lists_the_valid_ones():
    with pytest.raises(ValueError, match="A2C, DDPG, PPO, SAC, TD3"):
        train("direct_rl", algo="DQNX", steps=10)
    with pytest.raises(ValueError, match="valid agents"):
        train("lmpc", steps=10)


def test_unknown_policy_option_and_missing_file(params, tmp_path):
    with pytest.raises(ValueError, match="policy_path, algo, lmpc"):
        make_controller(ControllerConfig("direct_rl", params, {"policy": "x"}))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_controller(ControllerConfig("direct_rl", params, {"policy_path": str(tmp_path / "none.zip")}))
    with pytest.raises(ValueError, match="python -m benchmark train --agent direct_rl"):
        make_controller(ControllerConfig("direct_rl", params, {}))


# --------------------------------------------------------------------------------------------- sample efficiency


def test_steps_to_fraction_reads_negative_returns_as_improvement():
    t = [0, 1000, 2000, 3000, 4000]
    r = [-100.0, -80.0, -50.0, -40.0, -41.0]
    # 90 % of the way from -100 to the final -41 is -46.9: first reached at 3000.
    assert steps_to_fraction(t, r, target=-41.0) == 3000
    # A reference of -20 needs -28: never reached.
    assert math.isnan(steps_to_fraction(t, r, target=-20.0))
    assert steps_to_fraction(t, r, target=-100.0) == 0  # no improvement asked for
    eff = sample_efficiency(pd.DataFrame({"timesteps": t, "eval_return": r}), reference_return=-44.0)
    assert eff == {"steps_to_final": 3000.0, "steps_to_reference": 3000.0}  # -44 needs -49.6


def test_iqm_and_its_bootstrap_interval():
    assert iqm([1.0, 2.0, 3.0, 4.0, 100.0, -50.0, 2.5, 3.5]) == pytest.approx(np.mean([2.0, 2.5, 3.0, 3.5]))
    point, lo, hi = iqm_ci([3000.0, 4000.0, 5000.0, 7000.0, 10_000.0])
    assert lo <= point <= hi and lo >= 3000.0 and hi <= 10_000.0
    assert iqm_ci([4000.0])[0] == 4000.0 and math.isnan(iqm_ci([4000.0])[1])
    with pytest.raises(ValueError, match="budget"):
        iqm_ci([1.0, float("nan")])
