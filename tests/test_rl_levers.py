"""The RL levers beyond continuous TD3: discrete production levels and the algorithms that act in them, the rank
actions, the terminal guard, direct RL's steady-state map, n-step returns, and the rule's demonstrations in the
replay buffer."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agents import sb3, validation
from agents.actions import LevelsActionMap, SteadyMapActionMap, make_action_map, reachable_setpoint
from agents.demonstrations import (
    DemonstrationBuffer,
    DemonstrationOptions,
    add_demonstrations,
    check_demonstrations,
    demonstrated_action,
    setpoint_action,
)
from agents.envs import make_env
from agents.observations import EnvOptions
from agents.policy import PolicyController
from agents.rank_actions import RankActionMap, price_positions
from agents.training import Sb3Trainer, train, validation_scenarios
from agents.training_options import Sb3TrainingOptions
from baselines.lmpc import product_range
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.episode import run_episode
from benchmark.experiment import TrainingSpec
from benchmark.units import STEPS_PER_DAY

LEVELS = {"action": "levels", "levels": 5}


@pytest.fixture(scope="module")
def day():
    return validation_scenarios()[0]


def test_levels_are_the_range_ends_the_demand_and_evenly_between(params, day):
    action_map = make_action_map("rl_lmpc", params, None, LEVELS)
    assert isinstance(action_map, LevelsActionMap) and action_map.space.n == 5
    action_map.reset(day)
    setpoints = [action_map.inner.setpoint(action_map.normalised(i)) for i in range(5)]
    lo, hi = product_range(params)
    assert setpoints[0] == pytest.approx(lo) and setpoints[-1] == pytest.approx(hi)
    assert setpoints[2] == pytest.approx(day.demand_mol_s)
    assert np.diff(setpoints[:3]) == pytest.approx(np.full(2, (day.demand_mol_s - lo) / 2))
    assert np.diff(setpoints[2:]) == pytest.approx(np.full(2, (hi - day.demand_mol_s) / 2))
    for bad in (5, -1, 1.5, [0, 1]):
        with pytest.raises(ValueError, match="one integer in"):
            action_map.normalised(bad)


def test_levels_options_are_checked():
    for bad in (2, 4, 1, 3.0):
        with pytest.raises(ValueError, match="odd integer"):
            EnvOptions(action="levels", levels=bad)


def test_levels_env_passes_gymnasium_and_sb3_checks(params, day):
    env = make_env("rl_lmpc", params, [day], options=LEVELS)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env)
    env.reset(seed=0)
    _, _, _, _, info = env.step(4)  # the top level
    assert info["product_setpoint_mol_s"] == pytest.approx(product_range(params)[1])
    assert env.encoder(env._observation, env._previous_action)[-1] == pytest.approx(1.0)


def test_algorithms_must_fit_the_action_kind(params, day):
    for algo in ("DQN", "QRDQN"):
        with pytest.raises(ValueError, match="levels"):
            sb3.check_action_kind(algo, discrete=False)
    for algo in ("TD3", "SAC", "DDPG", "TQC", "CrossQ"):
        with pytest.raises(ValueError, match="continuously"):
            sb3.check_action_kind(algo, discrete=True)
    for algo in ("PPO", "A2C"):
        sb3.check_action_kind(algo, discrete=True)
        sb3.check_action_kind(algo, discrete=False)
    trainer = Sb3Trainer("rl_lmpc")
    with pytest.raises(ValueError, match="levels"):
        trainer.check(TrainingSpec(steps=2000), Sb3TrainingOptions(algo="DQN"))
    with pytest.raises(ValueError, match="continuously"):
        trainer.check(TrainingSpec(steps=2000), Sb3TrainingOptions(algo="TD3", env=LEVELS))
    trainer.check(TrainingSpec(steps=2000), Sb3TrainingOptions(algo="QRDQN", env=LEVELS))
    Sb3Trainer("direct_rl").check(TrainingSpec(steps=2000), Sb3TrainingOptions(algo="DQN", env=LEVELS))


@pytest.mark.parametrize("algo", ["TD3", "DQN"])
def test_the_agents_gamma_and_n_steps_reach_the_replay_buffer(params, day, algo):
    """With no buffer class given, SB3 2.9 builds an n-step buffer with the agent's own γ (SB3 issue 2274)."""
    options = LEVELS if algo == "DQN" else None
    kwargs = sb3.hyperparameters(algo, overrides={"n_steps": 3, "gamma": 0.97})
    model = sb3.algorithm_class(algo)("MlpPolicy", make_env("rl_lmpc", params, [day], options=options),
                                      device="cpu", **kwargs)
    buffer = model.replay_buffer
    assert isinstance(buffer, NStepReplayBuffer)
    assert (buffer.n_steps, buffer.gamma) == (3, 0.97)


def test_a_levels_policy_plays_a_day_as_a_controller(params, day):
    days = [day]
    references = validation.day_references(params, days, bound=False)
    result = train("rl_lmpc", "DQN", steps=200, seed=0, train_scenarios=days, eval_scenarios=days,
                   eval_every=100, env_options=LEVELS, algo_kwargs={"learning_starts": 50}, bound=False,
                   references=references, progress=False)
    model = sb3.load_model(result.best_policy, "DQN")
    controller = PolicyController("rl_lmpc", model, make_action_map("rl_lmpc", params, None, LEVELS), LEVELS)
    episode = run_episode(controller, day, params)
    assert episode.status == "ok", episode.error
    # The controller replays the validation pass that scored this checkpoint.
    assert validation.score_days(controller, params, days, references).savings_pct == pytest.approx(
        result.best_score, rel=1e-9)
    with pytest.raises(ValueError, match="acts in"):
        PolicyController("rl_lmpc", model, make_action_map("rl_lmpc", params, None, None), None)


@pytest.mark.parametrize(("agent", "continuous_action"), [("rl_lmpc", "centred"), ("direct_rl", "setpoint")])
def test_setpoint_actions_invert_the_action_maps(params, day, agent, continuous_action):
    continuous = make_action_map(agent, params, None, {"action": continuous_action, "action_scale": 0.5})
    continuous.reset(day)
    lo, hi = product_range(params)
    for setpoint in np.linspace(day.demand_mol_s - (day.demand_mol_s - lo) / 2,
                                day.demand_mol_s + (hi - day.demand_mol_s) / 2, 7):
        assert continuous.setpoint(setpoint_action(continuous, setpoint)) == pytest.approx(setpoint)
    levels = make_action_map(agent, params, None, LEVELS)
    levels.reset(day)
    assert int(setpoint_action(levels, hi + 5.0)) == 4 and int(setpoint_action(levels, day.demand_mol_s)) == 2
    assert int(setpoint_action(levels, lo + 0.1)) == 0


def test_demonstrations_are_the_rules_setpoints_with_the_envs_rewards(params, day):
    from baselines.rule import RuleController
    from benchmark.controller import ControllerConfig

    env = make_env("rl_lmpc", params, [day], options=LEVELS)
    model = sb3.algorithm_class("DQN")("MlpPolicy", env, device="cpu", **sb3.hyperparameters("DQN"))
    steps = add_demonstrations(model, env, DemonstrationOptions(days=1, epsilon=0.0), seed=0)
    assert steps == 96 and model.replay_buffer.size() == 96
    rule = RuleController(ControllerConfig("rule_lmpc", params, {}))
    rule.reset(day)
    expected = [int(setpoint_action(env.action_map, float(sp))) for sp in rule.schedule]
    assert model.replay_buffer.actions[:96, 0, 0].astype(int).tolist() == expected
    assert len(set(expected)) > 1  # the rule trades on this day
    replay = make_env("rl_lmpc", params, [day], options=LEVELS)
    replay.reset(seed=0)
    rewards = [replay.step(a)[1] for a in expected]
    assert model.replay_buffer.rewards[:96, 0] == pytest.approx(rewards, rel=1e-5)
    assert model.replay_buffer.dones[95, 0] == 1.0 and not model.replay_buffer.dones[:95, 0].any()


def test_demonstration_steps_count_towards_the_budget(params, day):
    references = validation.day_references(params, [day], bound=False)
    result = train("rl_lmpc", "DQN", steps=300, seed=0, train_scenarios=[day], eval_scenarios=[day], eval_every=100,
                   env_options=LEVELS, demonstrations={"days": 2}, algo_kwargs={"learning_starts": 50}, bound=False,
                   references=references, progress=False)
    assert result.timesteps == 300
    assert result.config["demonstrations"] == {"days": 2, "epsilon": 0.1, "share": 0.0}
    first = result.curve.iloc[0]
    assert first["timesteps"] == 192 and not first["candidate"]  # the untrained policy is never shipped
    with pytest.raises(ValueError, match="no budget is left"):
        train("rl_lmpc", "DQN", steps=150, seed=0, train_scenarios=[day], eval_scenarios=[day], env_options=LEVELS,
              demonstrations={"days": 2}, bound=False, references=references, progress=False)


def test_demonstration_options_are_checked():
    for bad in ({"days": -1}, {"days": 1.5}, {"epsilon": 2.0}, {"day": 3}, {"share": 1.0}, {"share": -0.1}):
        with pytest.raises(ValueError, match="demonstration"):
            DemonstrationOptions.from_mapping(bad)
    with pytest.raises(ValueError, match="direct_rl's need one of the actions setpoint, levels, rank_pairs"):
        Sb3Trainer("direct_rl").check(TrainingSpec(steps=2000), Sb3TrainingOptions(demonstrations={"days": 3}))
    Sb3Trainer("direct_rl").check(TrainingSpec(steps=2000),
                                  Sb3TrainingOptions(env={"action": "rank_share"}, demonstrations={"days": 3}))
    with pytest.raises(ValueError, match="rl_lmpc's need one of the actions centred, levels, rank_pairs"):
        Sb3Trainer("rl_lmpc").check(TrainingSpec(steps=2000),
                                    Sb3TrainingOptions(env={"action": "seed"}, demonstrations={"days": 3}))


def test_a_demonstration_share_of_every_batch_is_drawn_from_the_demonstrations():
    from gymnasium import spaces

    buffer = DemonstrationBuffer(200, spaces.Box(-1, 1, (2,)), spaces.Box(-1, 1, (1,)))
    for k in range(100):  # 10 demonstration transitions (reward 1), then 90 of the agent's own (reward 0)
        buffer.add(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 1)), np.array([float(k < 10)]),
                   np.array([False]), [{}])
    buffer.demonstrations, buffer.share = 10, 0.25
    np.random.seed(0)  # noqa: NPY002 - the buffer samples with NumPy's global generator, as SB3's
    assert buffer.sample(400).rewards.sum().item() == 100  # a quarter of the batch, exactly
    buffer.share = 0.0  # as SB3 samples: about a tenth from the demonstrations
    assert 20 < buffer.sample(400).rewards.sum().item() < 60


def test_a_demonstration_share_reaches_the_buffer_and_needs_a_one_step_buffer(params, day):
    references = validation.day_references(params, [day], bound=False)
    common = {"train_scenarios": [day], "eval_scenarios": [day], "eval_every": 100, "bound": False,
              "references": references, "progress": False}
    demonstrations = {"days": 2, "share": 0.5}
    result = train("rl_lmpc", "TD3", steps=300, seed=0, demonstrations=demonstrations,
                   algo_kwargs={"learning_starts": 50}, **common)
    assert result.config["demonstrations"] == {"days": 2, "epsilon": 0.1, "share": 0.5}
    env = make_env("rl_lmpc", params, [day])
    model = sb3.algorithm_class("TD3")("MlpPolicy", env, replay_buffer_class=DemonstrationBuffer, device="cpu")
    assert add_demonstrations(model, env, DemonstrationOptions(days=1, share=0.5), seed=0) == 96
    assert (model.replay_buffer.demonstrations, model.replay_buffer.share) == (96, 0.5)
    with pytest.raises(ValueError, match="demonstration days to draw from"):
        train("rl_lmpc", "TD3", steps=300, seed=0, demonstrations={"share": 0.5}, **common)
    with pytest.raises(ValueError, match="one-step replay buffer"):
        train("rl_lmpc", "TD3", steps=300, seed=0, demonstrations=demonstrations, algo_kwargs={"n_steps": 3}, **common)


def _demonstrated_pendulum(action: float, demonstrations: int, **kwargs):
    """TD3BC on Pendulum whose buffer holds ``demonstrations`` transitions, every one acting ``action``."""
    import gymnasium
    from stable_baselines3.common.logger import configure

    model = sb3.algorithm_class("TD3BC")("MlpPolicy", gymnasium.make("Pendulum-v1"), seed=0, device="cpu",
                                         learning_starts=0, batch_size=64, **kwargs)
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    for _ in range(demonstrations):
        obs = rng.uniform(-1, 1, (1, 3)).astype(np.float32)
        model.replay_buffer.add(obs, obs, np.array([[action]]), np.array([rng.normal()]), np.array([False]), [{}])
    model.replay_buffer.demonstrations = demonstrations
    return model


def test_td3bc_imitates_its_demonstrations_where_alpha_is_small():
    model = _demonstrated_pendulum(0.5, 256, bc_alpha=1e-3, policy_kwargs={"net_arch": [32, 32]})
    states = np.random.default_rng(1).uniform(-1, 1, (50, 3)).astype(np.float32)

    def largest_miss() -> float:  # Pendulum's actions are ±2: the demonstrated 0.5, scaled
        return float(np.abs(model.predict(states, deterministic=True)[0] / 2.0 - 0.5).max())

    untrained = largest_miss()
    model._current_progress_remaining = 1.0
    model.train(gradient_steps=400, batch_size=64)
    assert untrained > 0.3 and largest_miss() < 0.1


def test_td3bc_anneals_its_imitation_weight_and_needs_demonstrations():
    model = _demonstrated_pendulum(0.0, 0, bc_decay=0.75)
    model._current_progress_remaining = 1.0
    assert model.bc_weight() == 1.0
    model._current_progress_remaining = 0.0
    assert model.bc_weight() == pytest.approx(0.25)
    with pytest.raises(RuntimeError, match="needs demonstrations"):
        model.train(gradient_steps=1, batch_size=8)
    for bad in ({"bc_alpha": 0.0}, {"bc_decay": 1.5}):
        with pytest.raises(ValueError, match="bc_"):
            _demonstrated_pendulum(0.0, 0, **bad)


def test_td3bc_is_checked_before_it_trains():
    trainer, spec = Sb3Trainer("rl_lmpc"), TrainingSpec(steps=3000)
    with pytest.raises(ValueError, match="TD3BC imitates demonstrations"):
        trainer.check(spec, Sb3TrainingOptions(algo="TD3BC"))
    with pytest.raises(ValueError, match="overwrite them"):
        trainer.check(spec, Sb3TrainingOptions(algo="TD3BC", demonstrations={"days": 2},
                                               algo_kwargs={"buffer_size": 2000}))
    with pytest.raises(ValueError, match="one-step replay buffer"):
        trainer.check(spec, Sb3TrainingOptions(algo="TD3BC", demonstrations={"days": 2}, algo_kwargs={"n_steps": 3}))
    trainer.check(spec, Sb3TrainingOptions(algo="TD3BC", demonstrations={"days": 2}, algo_kwargs={"bc_decay": 1.0}))


def test_price_positions_rank_the_day_and_keep_the_settle_tail_off_the_dear_side():
    cheap, dear = price_positions(np.array([30.0, 10.0, 20.0, 10.0, 50.0]), settle_steps=2)
    assert cheap.tolist() == [3, 0, 2, 1, 4]  # ties in time order
    assert dear.tolist() == [0, 2, 1, 5, 5]  # the last two are never dear


@pytest.mark.parametrize("agent", ["rl_lmpc", "direct_rl"])
@pytest.mark.parametrize("kind", ["rank_pairs", "rank_share", "rank_rule"])
def test_the_rules_rank_action_plays_the_rules_schedule(params, day, kind, agent):
    """The rule's schedule is a constant rank action (its pair count; the whole paying share), so demonstrations
    are exact, through either agent's setpoint map."""
    from baselines.rule import RuleOptions, rule_schedule

    action_map = make_action_map(agent, params, None, {"action": kind})
    assert isinstance(action_map, RankActionMap) and action_map.space.shape == (1,)
    action_map.reset(day)
    schedule = rule_schedule(params, day, RuleOptions())
    assert np.count_nonzero(schedule != day.demand_mol_s) > 0  # the day trades
    action = demonstrated_action(action_map, schedule, 0)
    played = [action_map.setpoint(action, k) for k in range(len(schedule))]
    np.testing.assert_allclose(played, schedule, rtol=0, atol=1e-9)
    assert {action_map.setpoint(np.array([-1.0]), k) for k in range(96)} == {day.demand_mol_s}


def test_rank_ends_trade_to_the_range_ends_with_counts_chosen_apart(params, day):
    action_map = make_action_map("rl_lmpc", params, None, {"action": "rank_ends"})
    assert action_map.space.shape == (2,)
    action_map.reset(day)
    lo, hi = product_range(params)
    setpoints = np.array([action_map.setpoint(np.array([0.0, -0.5]), k) for k in range(96)])
    top, bottom = np.isclose(setpoints, hi), np.isclose(setpoints, lo)
    assert top.sum() == 24 and bottom.sum() == 12  # (0 + 1) / 2 · 48 and (−0.5 + 1) / 2 · 48
    assert np.isclose(setpoints, day.demand_mol_s).sum() == 60
    prices = day.forecast(0, 96)
    assert prices[top].max() <= prices[bottom].min()


def test_rank_features_are_each_quarter_hours_trading_threshold_in_the_observation(params, day):
    env = make_env("rl_lmpc", params, [day], options={"action": "rank_pairs"})
    gym_check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.encoder.names[-2:] == ("rank_cheap_action", "rank_dear_action")
    cheap, dear = price_positions(day.forecast(0, 96), 8)
    assert obs[-2:] == pytest.approx([cheap[0] / 24 - 1, min(dear[0] / 24 - 1, 5.0)])
    threshold = float(obs[-2])
    # Just above its threshold the first quarter hour is traded cheap, just below it is not.
    above = env.action_map.setpoint(np.array([min(1.0, threshold + 1e-3)]), 0)
    below = env.action_map.setpoint(np.array([max(-1.0, threshold - 1e-3)]), 0)
    if threshold < 1.0:
        assert above > day.demand_mol_s
    assert below <= day.demand_mol_s
    with pytest.raises(ValueError, match="the action map adds 2 values to the observation, got 0"):
        env.encoder(env._observation, np.zeros(1))


def test_rank_actions_demonstrate_only_as_pairs_or_shares():
    with pytest.raises(ValueError, match="action_scale"):
        EnvOptions(action="rank_ends", action_scale=0.5)
    with pytest.raises(ValueError, match="rl_lmpc's need one of the actions centred, levels, rank_pairs"):
        check_demonstrations("rl_lmpc", "TD3", EnvOptions(action="rank_ends"), DemonstrationOptions(days=2),
                             10_000, {})


def test_rank_share_counts_the_pairs_that_pay(params, day):
    from baselines.rule import RuleOptions, rule_schedule

    action_map = make_action_map("rl_lmpc", params, None, {"action": "rank_share"})
    action_map.reset(day)
    paying = int(np.count_nonzero(rule_schedule(params, day, RuleOptions()) > day.demand_mol_s))
    assert action_map.pairs == paying > 0
    half = np.array([action_map.setpoint(np.array([0.0]), k) for k in range(96)])
    assert np.count_nonzero(half > day.demand_mol_s) == int(np.ceil(paying / 2))
    assert np.count_nonzero(half > day.demand_mol_s) == np.count_nonzero(half < day.demand_mol_s)


def test_rank_rule_centres_the_rule_and_trades_every_pair_at_plus_one(params, day):
    share = make_action_map("rl_lmpc", params, None, {"action": "rank_share"})
    centred = make_action_map("rl_lmpc", params, None, {"action": "rank_rule"})
    for action_map in (share, centred):
        action_map.reset(day)
    assert centred.pairs == share.pairs == 40  # epex_da/2023-01-01: the rule trades 40 pairs
    assert centred.counts(np.array([0.0])) == share.counts(np.array([1.0])) == (40.0, 40.0)
    assert centred.counts(np.array([-0.5])) == share.counts(np.array([0.0])) == (20.0, 20.0)
    assert centred.counts(np.array([-1.0])) == (0.0, 0.0)
    assert centred.counts(np.array([1.0])) == (48.0, 48.0)  # every pair of the day
    # The features are each quarter hour's threshold on the action's own scale.
    for step in range(96):
        observation = type("At", (), {"step": step})()
        cheap_threshold = float(centred.features(observation)[0])
        if cheap_threshold < 1.0:
            assert centred.counts(np.array([cheap_threshold + 1e-6]))[0] > centred.cheap[step]
            assert centred.counts(np.array([max(cheap_threshold - 1e-6, -1.0)]))[0] <= centred.cheap[step] + 1e-4


@pytest.mark.parametrize("pairs", [0, 1, 47, 48])
def test_rank_rule_trades_every_pair_at_plus_one_whatever_the_rules_pairs(params, pairs):
    """At +1 every pair of the day (48), at 0 the rule's P, at −1 none; each quarter hour's feature is the action
    above which it is traded, 5 where it never is (the day's last positions)."""
    action_map = make_action_map("rl_lmpc", params, None, {"action": "rank_rule"})
    action_map.pairs = float(pairs)
    assert action_map.counts(np.array([1.0])) == (48.0, 48.0)
    assert action_map.counts(np.array([0.0])) == (pairs, pairs)
    assert action_map.counts(np.array([-1.0])) == (0.0, 0.0)
    actions = np.linspace(-1.0, 1.0, 2001)
    for position in range(STEPS_PER_DAY):
        action_map.cheap = action_map.dear = np.full(STEPS_PER_DAY, position)
        threshold = float(action_map.features(type("At", (), {"step": 0})())[0])
        traded = np.array([position < action_map.counts(np.array([a]))[0] for a in actions])
        if position >= 48:
            assert threshold == 5.0 and not traded.any()
        else:
            # Traded exactly above the threshold (to the grid's spacing).
            assert np.all(traded[actions > threshold + 1e-3]) and not np.any(traded[actions < threshold - 1e-3])


def test_reachable_setpoint_leaves_a_setpoint_alone_while_the_tank_can_return_in_time():
    demand, lower, upper, dt = 20.0, 15.0, 25.0, 900.0
    # 50 intervals to go: any setpoint in the range is kept.
    assert reachable_setpoint(25.0, 0.0, 50, demand, lower, upper, margin_steps=8) == 25.0
    assert reachable_setpoint(15.0, 0.0, 50, demand, lower, upper, margin_steps=8) == 15.0
    # 3 intervals after this one and the margin, 5 mol/s down each: a surplus of 15 intervals' worth at the top
    # of the range leaves room for none above the demand, and exactly the demand is the limit.
    surplus = 3 * 5.0 * dt
    assert reachable_setpoint(25.0, surplus, 12, demand, lower, upper, margin_steps=8) == pytest.approx(demand)
    # A larger surplus forces production below the demand now; a shortfall above it.
    assert reachable_setpoint(20.0, surplus + 2.0 * dt, 12, demand, lower, upper, 8) == pytest.approx(18.0)
    assert reachable_setpoint(20.0, -(3 * 5.0 + 1.0) * dt, 12, demand, lower, upper, 8) == pytest.approx(21.0)
    # Within the margin the setpoint returns the tank in one interval, inside the range.
    assert reachable_setpoint(25.0, 2.0 * dt, 5, demand, lower, upper, 8) == pytest.approx(18.0)
    assert reachable_setpoint(25.0, 50.0 * dt, 5, demand, lower, upper, 8) == lower


def _last_info_at_the_top(env) -> dict:
    """Play a day at action +1 (the product range's top) and return the last step's info."""
    env.reset(seed=0)
    done, info = False, {}
    while not done:
        _, _, done, _, info = env.step(np.ones(1, dtype=np.float32))
    return info


@pytest.mark.parametrize(("agent", "action"), [("rl_lmpc", "centred"), ("direct_rl", "setpoint")])
def test_the_terminal_guard_brings_a_policy_that_always_overproduces_back_to_the_target(params, day, agent, action):
    guarded = {"action": action, "terminal_guard": True}
    assert EnvOptions.from_mapping(guarded).record()["terminal_guard"] is True
    assert "terminal_guard" not in EnvOptions().record()  # an unguarded agent's identity as before
    info = _last_info_at_the_top(make_env(agent, params, [day], options=guarded))
    assert not info["plant_failed"]
    assert abs(info["outputs"]["n_tank_mol"] - TERMINAL_TANK_MOL) / TERMINAL_TANK_MOL < 0.02
    assert info["product_setpoint_mol_s"] < params.demand_mol_s + 1e-6  # the guard was acting at the end
    info = _last_info_at_the_top(make_env(agent, params, [day], options={"action": action}))
    assert info["outputs"]["n_tank_mol"] - TERMINAL_TANK_MOL > 0.1 * TERMINAL_TANK_MOL


def test_the_terminal_guard_needs_a_setpoint_and_a_boolean(params):
    for four_inputs in ("centred", "seed"):
        with pytest.raises(ValueError, match=f"terminal_guard holds a product setpoint; direct RL's '{four_inputs}'"):
            make_action_map("direct_rl", params, None, {"action": four_inputs, "terminal_guard": True})
    assert make_action_map("rl_lmpc", params, None, {"terminal_guard": True}).terminal_guard
    with pytest.raises(ValueError, match="terminal_guard = 1: expected bool"):
        EnvOptions.from_mapping({"terminal_guard": 1})


def test_direct_rls_setpoint_actions_go_through_the_steady_state_map(params, day):
    """Direct RL's setpoint actions ("setpoint", "levels", the rank actions) set the economic steady state's inputs
    at the setpoint; the level loop adds the sump's excess over that steady state's holdup to the drain, to be
    taken out within the interval."""
    from benchmark.controller import Observation
    from benchmark.plant import INPUT_NAMES, target_calculator

    rank = make_action_map("direct_rl", params, None, {"action": "rank_share", "terminal_guard": True})
    assert isinstance(rank, RankActionMap) and isinstance(rank.inner, SteadyMapActionMap)
    assert rank.inner.terminal_guard
    levels = make_action_map("direct_rl", params, None, LEVELS)
    assert isinstance(levels, LevelsActionMap) and isinstance(levels.inner, SteadyMapActionMap)
    action_map = make_action_map("direct_rl", params, None, {"action": "setpoint"})
    assert isinstance(action_map, SteadyMapActionMap) and action_map.space.shape == (1,)
    action_map.reset(day)
    calculator = target_calculator(params, day.demand_mol_s)
    setpoint = action_map.setpoint(np.array([0.5]))
    assert day.demand_mol_s < setpoint < product_range(params)[1]
    _, holdup = calculator.inputs_and_sump_holdup(setpoint)
    state = calculator.reference.state
    for excess in (0.0, 450.0):
        observation = Observation(step=10, time_s=9_000.0, state=state, outputs={"sump_holdup_mol": holdup + excess},
                                  previous_inputs=calculator.reference.inputs, forecast=day.forecast(10, 48))
        inputs = action_map(np.array([0.5]), observation).inputs
        expected = calculator.inputs(setpoint)
        expected[INPUT_NAMES.index("f_drain_mol_s")] += excess / 900.0
        np.testing.assert_allclose(inputs, expected, rtol=1e-12)
    with pytest.raises(ValueError, match="'setpoint' is direct RL's setpoint through the steady-state map"):
        make_action_map("rl_lmpc", params, None, {"action": "setpoint"})


def test_the_rule_through_the_steady_state_map_keeps_the_sump_in_its_band_but_for_the_jumps(params):
    """The rule's schedule (rank share +1) played through direct RL's map on a trading day: without the level
    loop the sump and ΔT_IRC leave their bands for 10 h of it; with it only the intervals right after a jump."""
    from benchmark.controller import Action
    from benchmark.episode import score_episode

    day = validation_scenarios()[0]  # epex_da/2023-01-01: the rule trades 40 quarter hours each way
    action_map = make_action_map("direct_rl", params, None, {"action": "rank_share", "terminal_guard": True})

    class RankRule:
        name = "rank_rule"

        def reset(self, scenario):
            action_map.reset(scenario)

        def act(self, observation):
            return Action(action_map(np.ones(1), observation).inputs)

    result = run_episode(RankRule(), day, params)
    assert result.status == "ok"
    kpis = score_episode(result.trajectory, day, params)
    assert kpis["viol_sump_time_s"] <= 2 * 900.0 and kpis["viol_dt_irc_time_s"] <= 4 * 900.0
    assert kpis["viol_impurity_time_s"] == 0.0 and kpis["viol_tank_time_s"] == 0.0
    assert abs(kpis["terminal_dev_pct"]) < 0.1
    assert result.trajectory["product_mol_s"].max() > day.demand_mol_s + 1.0  # it traded
