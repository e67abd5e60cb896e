"""Training and validation days, and the validation score of a policy: capture through the suite's own scorer.

Validation days (`validation_days`): ten days of the training period, held out from training, stratified so model
selection sees every kind of day: 3 from the days with negative prices, 4 from the volatile ones (the top third by
daily spread) and 3 from the calm ones (the bottom third), each stratum's days taken at evenly spaced ranks through
it (its 1/6, 3/6 and 5/6 quantiles for three), earlier strata first and no day twice (a volatile pick may have
negative quarter hours too: on the 2023 EPEX days 5 of the 10 do). The test days (the benchmark's `default` set)
are never seen.

Training days (`training_days`) are the rest of the period; `day_weights` over-samples days with more to gain:
a day is drawn with probability ∝ its `shift_value` (the price-only load-shifting proxy of
`benchmark.scenario_selection`) plus the mean shift value, so a day with nothing to shift is still drawn at about
half the average rate while the best days come up several times as often.

The score (`score_days`): each validation day is played with `benchmark.episode.run_episode` and scored with
`benchmark.episode.score_episode`, the code every benchmark cell uses, against references computed once per day
(the economic steady state and, unless switched off, the eNMPC perfect-information bound; in a run they are cells
of the result store, computed once: the bound costs about a minute a day). The validation capture is pooled over
the days, 100 · Σ (C_ref − C) / Σ (C_ref − C_bound) on adjusted costs, so a calm day without opportunity still counts a
loss, and a tiny opportunity cannot blow up the mean; a day whose episode failed counts as losing the whole
money at stake (reference energy × mean |price|).

Outside a run (a study, a tuning), `benchmark.training.stored_references` reads the references from a result
store's cells of the same day content, so the bound is paid for once per day and store.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from benchmark.controller import Controller, ControllerConfig, make_controller
from benchmark.episode import run_episode, score_episode
from benchmark.experiment import BOUND_CONTROLLER, REFERENCE_CONTROLLER
from benchmark.plant import PlantParameters
from benchmark.scenario_selection import shift_value
from benchmark.scenarios import Scenario
from benchmark.training import ValidationReference

VALIDATION_STRATA = (("negative", 3), ("volatile", 4), ("calm", 3))


def _stratum(days: Sequence[Scenario], name: str) -> list[Scenario]:
    if name == "negative":
        return sorted((d for d in days if d.negative_quarter_hours > 0), key=lambda d: (d.daily_spread, d.day))
    ranked = sorted(days, key=lambda d: (d.daily_spread, d.day))
    third = len(ranked) // 3
    return ranked[-third:] if name == "volatile" else ranked[:third]


def validation_days(period: Sequence[Scenario]) -> list[Scenario]:
    """The validation days of a training period (module docstring), by date."""
    picked: dict[object, Scenario] = {}
    for name, count in VALIDATION_STRATA:
        pool = [d for d in _stratum(period, name) if d.day not in picked]
        if len(pool) < count:
            raise ValueError(f"the training period has {len(pool)} free {name} days, validation needs {count}")
        for i in range(count):
            day = pool[int((2 * i + 1) * len(pool) / (2 * count))]
            picked[day.day] = day
    return sorted(picked.values(), key=lambda d: d.day)


def training_days(period: Sequence[Scenario]) -> list[Scenario]:
    """The training period without its validation days."""
    held_out = {d.day for d in validation_days(period)}
    return [d for d in period if d.day not in held_out]


def day_weights(days: Sequence[Scenario]) -> np.ndarray:
    """Sampling weights ∝ shift value + its mean (module docstring)."""
    values = np.array([shift_value(d.prices) for d in days])
    return values + values.mean() if values.mean() > 0 else np.ones(len(days))


# --------------------------------------------------------------------------------------------- references


def _kpis(name: str, params: PlantParameters, scenario: Scenario) -> dict[str, float]:
    controller = make_controller(ControllerConfig(name=name, params=params))
    result = run_episode(controller, scenario, params)
    if result.status != "ok":
        raise RuntimeError(f"validation reference {name} failed on {scenario.name}: {result.error}")
    return score_episode(result.trajectory, scenario, params)


def day_references(params: PlantParameters, scenarios: Sequence[Scenario], bound: bool = True
                   ) -> list[ValidationReference]:
    """Each day's references computed here, in this process (for a training outside a run; the runner computes
    them as cells on its executor and stores them like any cell)."""
    return [ValidationReference.from_kpis(s, _kpis(REFERENCE_CONTROLLER, params, s),
                                          _kpis(BOUND_CONTROLLER, params, s) if bound else None)
            for s in scenarios]


# --------------------------------------------------------------------------------------------- scoring


@dataclass(frozen=True)
class ValidationScore:
    """One pass of a controller over the validation days (module docstring for the pooled figures)."""

    capture_pct: float  # pooled; NaN without a bound or without opportunity
    savings_pct: float  # pooled, % of the money at stake
    cost: float  # mean adjusted cost per day
    violation_h: float  # mean per day of Σ over path constraints of the time in violation
    terminal_dev_pct: float  # mean |terminal tank deviation| [% of target]
    failed_days: int  # episodes that did not finish
    solver_failures: int  # decisions whose solver failed, summed
    return_: float = math.nan  # mean per day of the agent's return (when a reward was given)

    def row(self) -> dict[str, float]:
        return {f"eval_{k.rstrip('_')}": v for k, v in asdict(self).items()}


def score_days(controller: Controller, params: PlantParameters, scenarios: Sequence[Scenario],
               references: Sequence[ValidationReference],
               episode_return: Callable[[pd.DataFrame, Scenario], float] | None = None) -> ValidationScore:
    """Play ``controller`` on each day and pool its scores against the days' references; ``episode_return``
    (trajectory, day) → the agent's return of a day (finished or not), averaged into ``return_``."""
    saved, stake, opportunity = 0.0, 0.0, 0.0
    costs, violations, deviations, returns, failed, solver_failures = [], [], [], [], 0, 0
    for scenario, ref in zip(scenarios, references, strict=True):
        if ref.scenario_hash != scenario.content_hash:
            raise ValueError(f"reference of {ref.scenario} does not belong to {scenario.name}")
        result = run_episode(controller, scenario, params)
        stake += ref.money_at_stake
        opportunity += ref.opportunity
        if episode_return is not None:
            returns.append(episode_return(result.trajectory, scenario))
        if result.status != "ok":
            failed += 1
            saved -= ref.money_at_stake
            continue
        kpis = score_episode(result.trajectory, scenario, params)
        saved += ref.reference_cost - kpis["adjusted_cost"]
        costs.append(kpis["adjusted_cost"])
        violations.append(sum(v for k, v in kpis.items() if k.startswith("viol_") and k.endswith("_time_s")) / 3600)
        deviations.append(abs(kpis["terminal_dev_pct"]))
        solver_failures += int(kpis["solver_failures"])
    capture = 100.0 * saved / opportunity if np.isfinite(opportunity) and opportunity > 0 else math.nan
    return ValidationScore(capture_pct=capture, savings_pct=100.0 * saved / stake if stake > 0 else math.nan,
                           cost=_mean(costs), violation_h=_mean(violations), terminal_dev_pct=_mean(deviations),
                           failed_days=failed, solver_failures=solver_failures, return_=_mean(returns))


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan
