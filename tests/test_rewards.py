"""RL rewards (agents/rewards.py): the economic reward and its shaping, the seed reward, options and records.

Every expected number is worked out by hand from the module docstring's formulas (with 3.6e9 J = 1 MWh).
"""

from __future__ import annotations

import dataclasses
import math
from itertools import pairwise

import numpy as np
import pytest

from agents.envs import day_context, make_env
from agents.rewards import (
    DayContext,
    EconomicReward,
    SeedReward,
    day_inventory_value,
    economic_reward,
    failure_reward,
    path_penalties,
    reward_from_options,
    reward_record,
    terminal_penalty,
    trajectory_rewards,
)
from agents.training import validation_scenarios
from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, path_constraint
from benchmark.controller import Action, ControllerConfig, make_controller
from benchmark.episode import run_episode, score_episode
from benchmark.metrics import InventoryRates

TANK_RANGE = 3_456_000.0 - 864_000.0  # the tank constraint's upper − lower [mol]
TOLERANCE = 34_560.0  # the economic reward's default terminal tolerance: 2 % of 1 728 000 mol
INSIDE = {"impurity_ppm": 600.0, "dt_irc_k": 3.3, "n_tank_mol": TERMINAL_TANK_MOL, "sump_holdup_mol": 10_000.0}
# A made-up day: reference 300 kW, 36 kJ per stored mol, mean price 50 /MWh.
# A symmetric valuation (36 kJ/mol both ways) keeps the shaping arithmetic below readable; the asymmetric one is
# `benchmark.metrics.inventory_value`'s, tested there and in test_the_reward_values_inventory_as_the_scorer_does.
DAY = DayContext(reference_power_w=300e3, rates=InventoryRates(36_000.0, 36_000.0, 600.0, 2_200.0),
                 inventory_price=50.0, initial_sump_mol=INSIDE["sump_holdup_mol"])
POWERS = {"comp": 300e3, "liq": 10e3, "tur": 5e3}  # net 305 kW


@pytest.fixture(scope="module")
def day():
    return validation_scenarios()[0]


# --------------------------------------------------------------------------------------------- economic reward


def test_economic_reward_is_the_saving_against_the_reference_power():
    reward = EconomicReward()
    terms = reward.step(80.0, POWERS, TERMINAL_TANK_MOL, INSIDE, 1.0, False, DAY)
    # 80 /MWh · (300 − 305) kW · 0.25 h = −0.1; the interval's cost is 80 · 305 kW · 0.25 h = 6.1.
    assert terms.economic == pytest.approx(-0.1, rel=1e-12)
    assert terms.cost == pytest.approx(6.1, rel=1e-12)
    assert terms.path == {c.name: 0.0 for c in PATH_CONSTRAINTS}
    assert terms.terminal == 0.0 and terms.shaping == 0.0  # on target before and after: Φ = 0
    assert terms.total == pytest.approx(0.1 * -0.1, rel=1e-12)
    # Negative prices: using less than the reference costs money (−20 · (300 − 270) kW · 0.25 h = −0.15).
    below = reward.step(-20.0, {"comp": 270e3, "liq": 0.0, "tur": 0.0}, TERMINAL_TANK_MOL, INSIDE, 1.0, False, DAY)
    assert below.economic == pytest.approx(-0.15, rel=1e-12)
    assert below.cost == pytest.approx(-20.0 * 270e3 * 900.0 / 3.6e9, rel=1e-12)


def test_economic_reward_caps_each_path_penalty_per_step():
    reward = EconomicReward()
    # λ = 100 per range: ΔT_IRC 1 K below its 2 K floor over a 3 K range is 33.3 (under the cap of 50); impurity
    # 3000 ppm is a whole 1500 ppm range above, 100, capped at 50; sump 1000 mol above over 10 000 mol is 10.
    outputs = {**INSIDE, "dt_irc_k": 1.0, "impurity_ppm": 3000.0, "sump_holdup_mol": 16_000.0}
    terms = reward.step(50.0, POWERS, TERMINAL_TANK_MOL, outputs, 1.0, False, DAY)
    assert terms.path == pytest.approx({"impurity": 50.0, "dt_irc": 100.0 / 3.0, "tank": 0.0, "sump": 10.0})
    economic = 50.0 * (300e3 - 305e3) * 900.0 / 3.6e9
    assert terms.total == pytest.approx(0.1 * (economic - 50.0 - 100.0 / 3.0 - 10.0), rel=1e-12)
    # A 0 K ΔT_IRC (2 K below, 66.7 uncapped) is capped too; a lower cap and per-constraint weights apply.
    assert reward.step(50.0, POWERS, TERMINAL_TANK_MOL, {**INSIDE, "dt_irc_k": 0.0}, 1.0, False,
                       DAY).path["dt_irc"] == 50.0
    custom = EconomicReward(path_cap=20.0, path_weights={"sump": 30.0})
    terms = custom.step(50.0, POWERS, TERMINAL_TANK_MOL, outputs, 1.0, False, DAY)
    assert terms.path == pytest.approx({"impurity": 20.0, "dt_irc": 20.0, "tank": 0.0, "sump": 3.0})


def test_economic_terminal_credits_the_valuation_minus_the_tolerance_term():
    reward = EconomicReward(shaping="none")
    dev = 17_280.0  # 1 % above the target: half the tolerance
    outputs = {**INSIDE, "n_tank_mol": TERMINAL_TANK_MOL + dev}
    terms = reward.step(80.0, POWERS, TERMINAL_TANK_MOL, outputs, 24.0, True, DAY)
    value = dev * 36_000.0 * 50.0 / 3.6e9  # 8.64: what the scorer's adjusted cost credits
    tolerance = 20.0 * (dev / TOLERANCE) ** 2  # 5.0
    assert value == pytest.approx(8.64) and tolerance == pytest.approx(5.0)
    assert terms.terminal == pytest.approx(tolerance - value, rel=1e-12)  # a penalty of −3.64
    assert terms.total == pytest.approx(0.1 * (-0.1 + value - tolerance), rel=1e-12)
    # A shortfall pays for its valuation and the tolerance term.
    short = reward.step(80.0, POWERS, TERMINAL_TANK_MOL, {**INSIDE, "n_tank_mol": TERMINAL_TANK_MOL - dev},
                        24.0, True, DAY)
    assert short.terminal == pytest.approx(tolerance + value, rel=1e-12)
    # Not the last interval: no terminal term whatever the tank.
    assert reward.step(80.0, POWERS, TERMINAL_TANK_MOL, outputs, 23.75, False, DAY).terminal == 0.0
    # Ending on target exactly: nothing (no 0 · inf from a degenerate day either).
    degenerate = DayContext(300e3, DAY.rates, math.inf, INSIDE["sump_holdup_mol"])
    assert reward.step(80.0, POWERS, TERMINAL_TANK_MOL, INSIDE, 24.0, True, degenerate).terminal == 0.0


def test_economic_shaping_terms_by_hand():
    reward = EconomicReward(shaping="tolerance", gamma=0.99)  # w_T = 20 at a 34 560 mol miss
    before, after = TERMINAL_TANK_MOL + TOLERANCE, TERMINAL_TANK_MOL + TOLERANCE / 2  # Φ = −20 and −5
    assert reward.potential(before, DAY) == pytest.approx(-20.0)
    assert reward.potential(after, DAY) == pytest.approx(-5.0)
    mid = reward.step(80.0, POWERS, before, {**INSIDE, "n_tank_mol": after}, 12.0, False, DAY)
    assert mid.shaping == pytest.approx(0.99 * -5.0 + 20.0, rel=1e-12)  # γΦ(s') − Φ(s) = 15.05
    assert mid.total == pytest.approx(0.1 * (-0.1 + 15.05), rel=1e-12)
    # At the day's end Φ(s_T) = 0: the shaping is −Φ(s) alone.
    last = reward.step(80.0, POWERS, before, {**INSIDE, "n_tank_mol": after}, 24.0, True, DAY)
    assert last.shaping == pytest.approx(20.0, rel=1e-12)
    off = EconomicReward(shaping="none")
    assert off.potential(before, DAY) == 0.0
    assert off.step(80.0, POWERS, before, {**INSIDE, "n_tank_mol": after}, 12.0, False, DAY).shaping == 0.0


def test_the_reward_values_inventory_as_the_scorer_does(params):
    """The last interval pays the scorer's asymmetric valuation of the tank and the sump (one function,
    `benchmark.metrics.inventory_value`): a mol short costs the shortfall rate, a mol over earns the surplus rate."""
    scenario = validation_scenarios()[0]
    day = day_context(params, scenario)
    assert day.rates.tank_shortfall_j_per_mol > 2 * day.rates.tank_surplus_j_per_mol > 0
    assert day.inventory_price == pytest.approx(float(np.mean(scenario.prices)))
    reward = EconomicReward(terminal_weight=0.0, shaping="none")
    for tank_dev, sump_dev in ((10_000.0, 0.0), (-10_000.0, 0.0), (0.0, 400.0), (0.0, -2_000.0)):
        outputs = {**INSIDE, "n_tank_mol": TERMINAL_TANK_MOL + tank_dev,
                   "sump_holdup_mol": day.initial_sump_mol + sump_dev}
        last = reward.step(80.0, POWERS, TERMINAL_TANK_MOL, outputs, 24.0, True, day)
        rate = {True: (day.rates.tank_surplus_j_per_mol, day.rates.sump_surplus_j_per_mol),
                False: (day.rates.tank_shortfall_j_per_mol, day.rates.sump_shortfall_j_per_mol)}
        energy = tank_dev * rate[tank_dev > 0][0] + sump_dev * rate[sump_dev > 0][1]
        assert -last.terminal == pytest.approx(energy * day.inventory_price / 3.6e9, rel=1e-12)
        assert -last.terminal == day_inventory_value(TERMINAL_TANK_MOL + tank_dev, day, day.initial_sump_mol + sump_dev)


def test_inventory_shaping_pays_each_step_what_the_scorer_credits_its_product():
    reward = EconomicReward(gamma=0.99)  # by default Φ holds the inventory's value and the tolerance term
    assert reward.shaping == EconomicReward().shaping == "inventory" and EconomicReward().gamma == 1.0
    before, after = TERMINAL_TANK_MOL + TOLERANCE, TERMINAL_TANK_MOL + TOLERANCE / 2
    # value(h) = h · 36 kJ/mol · 50 /MWh / 3.6e9 J/MWh: 17.28 at the tolerance, 8.64 at half of it.
    assert reward.potential(before, DAY) == pytest.approx(17.28 - 20.0)
    assert reward.potential(after, DAY) == pytest.approx(8.64 - 5.0)
    mid = reward.step(80.0, POWERS, before, {**INSIDE, "n_tank_mol": after}, 12.0, False, DAY)
    assert mid.shaping == pytest.approx(0.99 * 3.64 + 2.72, rel=1e-12)
    # Below the target, drawing 900 mol from the tank costs its value at once (γ = 1 isolates the trade).
    flat = EconomicReward(gamma=1.0, terminal_weight=0.0)
    draw = flat.step(80.0, POWERS, TERMINAL_TANK_MOL, {**INSIDE, "n_tank_mol": TERMINAL_TANK_MOL - 900.0}, 12.0,
                     False, DAY)
    assert draw.shaping == pytest.approx(-900.0 * 36_000.0 * 50.0 / 3.6e9, rel=1e-12)  # −0.45
    # The last interval: the terminal credit and −Φ(s) cancel the shaping paid so far, Φ(s_T) = 0.
    last = reward.step(80.0, POWERS, before, {**INSIDE, "n_tank_mol": after}, 24.0, True, DAY)
    assert last.shaping == pytest.approx(20.0 - 17.28, rel=1e-12)
    assert last.terminal == pytest.approx(5.0 - 8.64, rel=1e-12)
    with pytest.raises(ValueError, match="unknown shaping"):
        EconomicReward(shaping="tank")


def test_value_shaping_pays_the_inventory_each_step_and_the_tolerance_at_the_end():
    """Φ = V alone: an excursion of the tank costs no tolerance penalty until the day ends, and every shaping
    telescopes to the same day's return (γ = 1), whichever terms the potential holds."""
    reward = EconomicReward(shaping="value")
    before, after = TERMINAL_TANK_MOL + TOLERANCE, TERMINAL_TANK_MOL + TOLERANCE / 2
    assert reward.potential(before, DAY) == pytest.approx(17.28)  # the value, no −20 of the tolerance term
    mid = reward.step(80.0, POWERS, before, {**INSIDE, "n_tank_mol": after}, 12.0, False, DAY)
    assert mid.shaping == pytest.approx(8.64 - 17.28, rel=1e-12)
    tanks = TERMINAL_TANK_MOL + np.array([0.0, 3.0, 5.0, 4.0, 1.5]) * TOLERANCE  # fills for hours, ends 1.5 h_tol up
    returns = {}
    for shaping in ("inventory", "value", "tolerance", "none"):
        r = EconomicReward(shaping=shaping)
        steps = [r.step(80.0, POWERS, a, {**INSIDE, "n_tank_mol": b}, 6.0 * (k + 1), k == len(tanks) - 2, DAY)
                 for k, (a, b) in enumerate(pairwise(tanks))]
        returns[shaping] = sum(t.total for t in steps)
        if shaping == "inventory":
            assert max(abs(t.shaping) for t in steps) > 10 * abs(returns[shaping])  # the intraday swings
    assert returns["value"] == pytest.approx(returns["inventory"], rel=1e-12)
    assert returns["none"] == pytest.approx(returns["inventory"], rel=1e-12)


def test_economic_failure_penalty_is_bounded_whatever_the_time_left():
    reward = EconomicReward()
    tank = TERMINAL_TANK_MOL + TOLERANCE  # Φ = 17.28 − 20 = −2.72
    # −failure_penalty, plus the shaping to the end state (−Φ(s) = +2.72), scaled: 0.1 · (−1000 + 2.72).
    assert reward.failure(1, tank, DAY) == pytest.approx(-99.728, rel=1e-12)
    assert reward.failure(96, tank, DAY) == reward.failure(1, tank, DAY)
    assert reward.failure(50, TERMINAL_TANK_MOL, DAY) == pytest.approx(-100.0, rel=1e-12)
    assert EconomicReward(shaping="tolerance").failure(96, tank, DAY) == pytest.approx(-98.0, rel=1e-12)
    assert EconomicReward(shaping="none").failure(96, tank, DAY) == pytest.approx(-100.0, rel=1e-12)
    # Bounded whatever the tank: Φ ≤ max_h (value(h) − tolerance(h)) = 3.73 here, so a failure costs at most
    # 0.1 · (1000 + 3.73); a tank far below its target makes Φ negative, the failure milder than −100.
    assert reward.failure(96, 0.0, DAY) >= -100.0
    worst = min(reward.failure(96, TERMINAL_TANK_MOL + h, DAY) for h in np.linspace(-2e6, 2e6, 4001))
    assert -100.38 < worst < -100.0
    with pytest.raises(ValueError, match="intervals_left"):
        reward.failure(0, tank, DAY)


def test_economic_return_is_the_saving_on_adjusted_cost(params, day):
    """Without penalties, tolerance and shaping the return is C_ref − C on the scorer's adjusted costs."""

    class Constant:
        name = "constant"

        def reset(self, scenario):
            pass

        def act(self, observation):
            return Action(inputs=np.array([40.0, 0.02, 0.52, 1.0]))  # more air than the economic point

    reference = run_episode(make_controller(ControllerConfig("steady_state", params)), day, params).trajectory
    trajectory = run_episode(Constant(), day, params).trajectory
    reward = EconomicReward(shaping="none", terminal_weight=0.0, path_weight=0.0)
    rewards = trajectory_rewards(trajectory, reward, day_context(params, day), day.initial_tank_mol)
    saving = score_episode(reference, day, params)["adjusted_cost"] - score_episode(trajectory, day, params)[
        "adjusted_cost"]
    assert rewards.shape == (96,)
    assert rewards.sum() / 0.1 == pytest.approx(saving, abs=1e-5)
    assert abs(saving) > 0.5  # a real difference, not 0 == 0


# --------------------------------------------------------------------------------------------- shaping telescopes


def _random_episode(env, scenario, seed: int):
    """Rewards of a random policy's episode (actions from a seeded generator) and the actions played."""
    rng = np.random.default_rng(seed)
    env.reset(options={"scenario": scenario})
    rewards, actions, done = [], [], False
    while not done:
        action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        _, reward, done, truncated, info = env.step(action)
        assert not truncated and not info["plant_failed"]
        rewards.append(reward)
        actions.append(action)
    return np.asarray(rewards), actions


def _discounted(rewards: np.ndarray, gamma: float) -> float:
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


@pytest.mark.parametrize(("gamma", "shaping"), [(1.0, "inventory"), (0.9, "inventory"),
                                                   (0.99, "tolerance")])
def test_shaping_telescopes_to_minus_the_initial_potential(params, day, gamma, shaping):
    """Σ γ^t r_shaped − Σ γ^t r_unshaped = γ^T Φ(s_T) − Φ(s_0) = −Φ(s_0) (Φ(s_T) = 0 at the day's end)."""
    start = dataclasses.replace(day, initial_tank_mol=TERMINAL_TANK_MOL + 72_000.0)  # Φ(s_0) ≠ 0
    shaped_env = make_env("direct_rl", params, [start], reward=EconomicReward(gamma=gamma, shaping=shaping))
    plain_env = make_env("direct_rl", params, [start], reward=EconomicReward(gamma=gamma, shaping="none"))
    shaped, actions = _random_episode(shaped_env, start, seed=7)
    plain_env.reset(options={"scenario": start})
    plain = np.array([plain_env.step(a)[1] for a in actions])
    assert len(shaped) == len(plain) == 96
    # −Φ(s_0) = 20 · (72 000 / 34 560)² (8.680555... scaled by reward_scale 0.1) − the inventory's value.
    context = day_context(params, start)
    value = day_inventory_value(TERMINAL_TANK_MOL + 72_000.0, context) if shaping == "inventory" else 0.0
    expected = 0.1 * (20.0 * (72_000.0 / TOLERANCE) ** 2 - value)
    difference = _discounted(shaped, gamma) - _discounted(plain, gamma)
    assert difference == pytest.approx(expected, rel=1e-9, abs=1e-9)
    # The rewards are not trivially equal step by step: the shaping moves reward between steps.
    assert np.max(np.abs(shaped - plain)) > 1e-3
    # The same from the recorded trajectory, with the rewards `trajectory_rewards` gives.
    trajectory = _replay(params, start, actions)
    from_trajectory = (trajectory_rewards(trajectory, EconomicReward(gamma=gamma, shaping=shaping), context,
                                          start.initial_tank_mol),
                       trajectory_rewards(trajectory, EconomicReward(gamma=gamma, shaping="none"), context,
                                          start.initial_tank_mol))
    assert from_trajectory[0] == pytest.approx(shaped, rel=1e-9, abs=1e-12)
    assert _discounted(from_trajectory[0], gamma) - _discounted(from_trajectory[1], gamma) == pytest.approx(
        expected, rel=1e-9, abs=1e-9)


def _replay(params, scenario, actions):
    """The benchmark episode of the env's direct action map fed ``actions``."""
    from agents.actions import DirectActionMap

    class Replay:
        name = "replay"

        def reset(self, s):
            self.k, self.map = 0, DirectActionMap(params)
            self.map.reset(s)

        def act(self, observation):
            inputs = self.map(actions[self.k], observation).inputs
            self.k += 1
            return Action(inputs=inputs)

    result = run_episode(Replay(), scenario, params)
    assert result.status == "ok", result.error
    return result.trajectory


# --------------------------------------------------------------------------------------------- seed reward


def test_seed_economic_term_is_minus_price_times_energy():
    # 80 /MWh · (300 + 10 − 5) kW · 0.25 h = 6.1
    assert economic_reward(80.0, 300e3, 10e3, 5e3, 900.0) == pytest.approx(-6.1, rel=1e-12)
    assert economic_reward(-20.0, 300e3, 0.0, 0.0, 900.0) == pytest.approx(1.5, rel=1e-12)


def test_seed_path_penalties_match_hand_computation():
    outputs = {"impurity_ppm": 1800.0, "dt_irc_k": 1.5, "n_tank_mol": 2.0e6, "sump_holdup_mol": 16_000.0}
    # λ = 100 per constraint range: 300/1500 ppm, 0.5/3 K, inside, 1000/10000 mol; uncapped.
    assert path_penalties(outputs, SeedReward()) == pytest.approx(
        {"impurity": 20.0, "dt_irc": 100.0 * 0.5 / 3.0, "tank": 0.0, "sump": 10.0})
    assert path_penalties(INSIDE, SeedReward()) == {c.name: 0.0 for c in PATH_CONSTRAINTS}
    pen = path_penalties(outputs, SeedReward(path_weight=10.0, path_weights={"dt_irc": 300.0}))
    assert pen["dt_irc"] == pytest.approx(50.0) and pen["impurity"] == pytest.approx(2.0)
    far = {**outputs, "impurity_ppm": 150_000.0}  # 148 500 ppm above: 99 ranges, 9 900, not capped
    assert path_penalties(far, SeedReward())["impurity"] == pytest.approx(9_900.0)


def test_seed_terminal_penalty_is_zero_before_t_a_and_quadratic_after():
    reward = SeedReward()
    tank = TERMINAL_TANK_MOL + 100_000.0
    assert terminal_penalty(tank, 19.75, reward) == 0.0
    assert terminal_penalty(tank, 20.0, reward) == 0.0  # active only for t > t_a
    expected = 10_000.0 * (100_000.0 / TANK_RANGE) ** 2
    assert terminal_penalty(tank, 20.25, reward) == pytest.approx(expected, rel=1e-12)
    assert terminal_penalty(TERMINAL_TANK_MOL - 100_000.0, 24.0, reward) == pytest.approx(expected, rel=1e-12)
    assert terminal_penalty(TERMINAL_TANK_MOL, 24.0, reward) == 0.0


def test_seed_step_combines_and_scales_the_terms():
    reward = SeedReward(reward_scale=0.5)
    outputs = {**INSIDE, "dt_irc_k": 1.0, "n_tank_mol": TERMINAL_TANK_MOL + 50_000.0}
    terms = reward.step(100.0, {"comp": 300e3, "liq": 0.0, "tur": 5e3}, TERMINAL_TANK_MOL, outputs, 22.0, False,
                        DAY)
    economic = -100.0 * 295e3 * 900.0 / 3.6e9  # −7.375
    dt_pen = 100.0 * 1.0 / 3.0
    term_pen = 10_000.0 * (50_000.0 / TANK_RANGE) ** 2
    assert terms.economic == pytest.approx(economic) and terms.cost == pytest.approx(-economic)
    assert terms.penalty == pytest.approx(dt_pen + term_pen) and terms.shaping == 0.0
    assert terms.total == pytest.approx(0.5 * (economic - dt_pen - term_pen), rel=1e-12)
    # The reference power and the tank before do not enter the seed reward.
    other = reward.step(100.0, {"comp": 300e3, "liq": 0.0, "tur": 5e3}, 0.0, outputs, 22.0, False,
                        DayContext(0.0, InventoryRates(0.0, 0.0, 0.0, 0.0), 0.0, 0.0))
    assert other.total == terms.total


def test_seed_failure_penalty_counts_every_interval_left():
    assert failure_reward(10, SeedReward()) == pytest.approx(-0.1 * 2000.0 * 10)
    assert SeedReward().failure(95, TERMINAL_TANK_MOL, DAY) == pytest.approx(-0.1 * 2000.0 * 95)
    with pytest.raises(ValueError, match="intervals_left"):
        failure_reward(0, SeedReward())


# --------------------------------------------------------------------------------------------- options


def test_reward_from_options_builds_either_kind_and_rejects_unknown_options():
    assert reward_from_options(None) == EconomicReward()
    assert reward_from_options({}) == EconomicReward()
    assert reward_from_options({"kind": "seed", "terminal_start_h": 18.0}) == SeedReward(terminal_start_h=18.0)
    custom = EconomicReward(path_cap=10.0)
    assert reward_from_options(custom) is custom
    with pytest.raises(ValueError, match="unknown reward kind 'shaped'; valid: economic, seed"):
        reward_from_options({"kind": "shaped"})
    with pytest.raises(ValueError, match=r"unknown economic reward option\(s\) \['lambda'\]"):
        reward_from_options({"lambda": 3.0})
    # Options of the other kind are not silently ignored.
    with pytest.raises(ValueError, match=r"unknown economic reward option.*terminal_start_h"):
        reward_from_options({"terminal_start_h": 18.0})
    with pytest.raises(ValueError, match=r"unknown seed reward option.*path_cap"):
        reward_from_options({"kind": "seed", "path_cap": 1.0})


@pytest.mark.parametrize(("kind", "values", "message"), [
    ("economic", {"path_weights": {"purity": 1.0}}, "unknown path constraint"),
    ("seed", {"path_weights": {"purity": 1.0}}, "unknown path constraint"),
    ("economic", {"terminal_weight": -1.0}, "terminal_weight"),
    ("economic", {"path_cap": math.nan}, "path_cap"),
    ("economic", {"failure_penalty": math.inf}, "failure_penalty"),
    ("economic", {"path_weights": {"sump": -2.0}}, "path_weights"),
    ("economic", {"terminal_tolerance_mol": 0.0}, "terminal_tolerance_mol"),
    ("economic", {"gamma": 0.0}, "gamma"),
    ("economic", {"gamma": 1.5}, "gamma"),
    ("seed", {"terminal_weight": -1.0}, "terminal_weight"),
    ("seed", {"terminal_start_h": 25.0}, "terminal_start_h"),
    ("seed", {"reward_scale": "0.1"}, "reward_scale"),
])
def test_rewards_reject_bad_values(kind, values, message):
    with pytest.raises(ValueError, match=message):
        reward_from_options({"kind": kind, **values})


def test_reward_records_round_trip_and_weights_stay_frozen():
    weights = {"dt_irc": 300.0}
    for reward in (EconomicReward(path_weights=weights, gamma=0.95, shaping="none"),
                   SeedReward(path_weights=weights, terminal_start_h=18.0)):
        record = reward_record(reward)
        assert record["kind"] == reward.kind and record["path_weights"] == {"dt_irc": 300.0}
        assert reward_from_options(record) == reward
        assert isinstance(record["path_weights"], dict)  # plain data: JSON-serialisable
    reward = EconomicReward(path_weights=weights)
    weights["dt_irc"] = 5.0  # the caller's dict changes later, but a built reward keeps its weights
    assert reward.weight(path_constraint("dt_irc")) == 300.0
    assert reward.weight(path_constraint("sump")) == 100.0
