"""Validation of a training: the stratified validation days and their scores against the references."""

from __future__ import annotations

import dataclasses
import math
from datetime import date, timedelta

import numpy as np
import pytest

from agents import validation
from agents.training import selection_score, training_scenarios, validation_scenarios
from benchmark.controller import ControllerConfig, make_controller
from benchmark.episode import run_episode, score_episode
from benchmark.scenarios import Scenario, get_set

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
