"""The price-rank rule executed by the LMPC (`baselines.rule`, registered "rule_lmpc")."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.lmpc import product_range
from baselines.rule import RuleOptions, marginal_powers, rank_schedule
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.controller import ControllerConfig, make_controller
from benchmark.episode import run_episode, score_episode
from benchmark.plant import PlantParameters
from benchmark.scenarios import get_set

PARAMS = PlantParameters()


def test_rank_schedule_pairs_the_cheapest_with_the_dearest_where_it_pays():
    prices = np.array([10.0, 100.0, 50.0, 200.0])
    both = rank_schedule(prices, demand=18.0, swing=2.0, pairs=2, up_power_w=1.0, down_power_w=1.0)
    assert both.tolist() == [20.0, 16.0, 20.0, 16.0]  # 10 with 200, 50 with 100
    # Making more costs three times what making less saves: 200 > 3 · 10 pays, 100 > 3 · 50 does not.
    first = rank_schedule(prices, 18.0, 2.0, pairs=2, up_power_w=3.0, down_power_w=1.0)
    assert first.tolist() == [20.0, 18.0, 18.0, 16.0]
    assert rank_schedule(prices, 18.0, 2.0, pairs=1, up_power_w=1.0, down_power_w=1.0).tolist() == [
        20.0, 18.0, 18.0, 16.0]
    assert np.all(rank_schedule(prices, 18.0, 2.0, pairs=0, up_power_w=1.0, down_power_w=1.0) == 18.0)
    # Every pair makes as much more as less: the tank ends where it started.
    rng = np.random.default_rng(0)
    for _ in range(20):
        schedule = rank_schedule(rng.normal(80.0, 60.0, 96), 18.0, 5.0, 48, 3.5, 1.0)
        assert schedule.sum() == pytest.approx(96 * 18.0)


def test_rank_schedule_never_makes_less_in_the_settle_tail():
    prices = np.array([10.0, 50.0, 20.0, 300.0])  # the dearest quarter hour is the day's last
    schedule = rank_schedule(prices, 18.0, 2.0, pairs=2, up_power_w=1.0, down_power_w=1.0, settle_steps=1)
    assert schedule.tolist() == [20.0, 16.0, 18.0, 18.0]  # 10 pairs with 50 instead; 20 has no partner left
    assert schedule.sum() == pytest.approx(4 * 18.0)


def test_rank_schedule_on_negative_and_flat_prices():
    # Paid to consume at −50: making more there beats making less at 20 even at three times the power.
    assert rank_schedule(np.array([-50.0, 20.0]), 18.0, 2.0, 1, 3.0, 1.0).tolist() == [20.0, 16.0]
    assert np.all(rank_schedule(np.full(96, 70.0), 18.0, 2.0, 48, 3.0, 1.0) == 18.0)  # nothing to trade
    with pytest.raises(ValueError, match="finite prices"):
        rank_schedule(np.array([1.0, np.nan]), 18.0, 2.0, 1, 3.0, 1.0)


def test_marginal_powers_make_more_dearer_than_less_saves():
    demand = PARAMS.demand_mol_s
    lower, upper = product_range(PARAMS)
    swing = min(demand - lower, upper - demand)
    up, down = marginal_powers(PARAMS, demand, swing)
    # Above demand the liquefier adds power; below it the column saves less: the trade needs a price spread.
    assert up > down > 0


@pytest.mark.parametrize(("options", "message"), [
    ({"pairs": -1}, "pairs must be an integer in"),
    ({"pairs": 49}, "pairs must be an integer in"),
    ({"pairs": 2.5}, "pairs"),
    ({"swing": -1.0}, "swing must be >= 0"),
    ({"settle_steps": 97}, "settle_steps must be an integer in"),
    ({"horizon": 8}, r"unknown rule_lmpc option\(s\) \['horizon'\]"),
    ({"lmpc": {"horizn": 8}}, "horizn"),
])
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        RuleOptions.from_mapping(options)


def test_rule_saves_against_the_steady_state_on_a_volatile_day_and_ends_on_target():
    day = max((d for d in get_set("default") if d.market.startswith("epex")), key=lambda d: d.daily_spread)
    kpis, controllers = {}, {}
    for name in ("steady_state", "rule_lmpc"):
        controllers[name] = make_controller(ControllerConfig(name=name, params=PARAMS))
        result = run_episode(controllers[name], day, PARAMS)
        assert result.status == "ok", result.error
        assert not result.trajectory["solver_failed"].any()
        kpis[name] = score_episode(result.trajectory, day, PARAMS)
    rule = kpis["rule_lmpc"]
    assert rule["adjusted_cost"] < kpis["steady_state"]["adjusted_cost"]
    assert abs(rule["terminal_dev_pct"]) <= 2.0
    assert abs(result.trajectory["n_tank_mol"].iloc[-1] - TERMINAL_TANK_MOL) < 0.02 * TERMINAL_TANK_MOL
    assert sum(value for key, value in rule.items() if key.endswith("_time_s") and key.startswith("viol_")) == 0.0
    assert abs(rule["terminal_sump_dev_mol"]) < 250.0  # the settle tail brought the sump back
    schedule = controllers["rule_lmpc"].schedule
    assert schedule.max() > day.demand_mol_s > schedule.min()  # it did trade
