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
(`day_references`: the economic steady state and, unless switched off, the eNMPC perfect-information bound),
cached on disk because the bound costs about a minute a day. The validation capture is pooled over the days,
100 · Σ (C_ref − C) / Σ (C_ref − C_bound) on adjusted costs, so a calm day without opportunity still counts a
loss, and a tiny opportunity cannot blow up the mean; a day whose episode failed counts as losing the whole
money at stake (reference energy × mean |price|).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from benchmark.controller import Controller, ControllerConfig, make_controller
from benchmark.episode import run_episode, score_episode
from benchmark.plant import PlantParameters
from benchmark.scenario_selection import shift_value
from benchmark.scenarios import Scenario

VALIDATION_STRATA = (("negative", 3), ("volatile", 4), ("calm", 3))
REFERENCE_CONTROLLER = "steady_state"
BOUND_CONTROLLER = "enmpc"
# The code a cached day reference depends on: the plant, the two controllers, playing and scoring.
_REFERENCE_SOURCES = ("benchmark/plant", "benchmark/episode.py", "benchmark/metrics.py", "benchmark/constraints.py",
                      "baselines/steady_state.py", "baselines/enmpc.py")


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


@dataclass(frozen=True)
class DayReference:
    """A validation day's references: the economic steady state's adjusted cost and energy, the bound's cost."""

    scenario: str
    scenario_hash: str
    reference_cost: float
    reference_energy_mwh: float
    mean_abs_price: float
    bound_cost: float  # NaN without a bound

    @property
    def money_at_stake(self) -> float:
        return self.reference_energy_mwh * self.mean_abs_price

    @property
    def opportunity(self) -> float:
        return self.reference_cost - self.bound_cost


def _source_hash() -> str:
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for entry in _REFERENCE_SOURCES:
        path = root / entry
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(str(file.relative_to(root)).encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()[:16]


def _cache_file(cache_dir: Path, params: PlantParameters, scenario: Scenario, bound: bool) -> Path:
    key = json.dumps([scenario.content_hash, repr(params), bound, _source_hash()])
    return cache_dir / f"{hashlib.sha256(key.encode()).hexdigest()[:20]}.json"


def _adjusted_cost(name: str, params: PlantParameters, scenario: Scenario) -> dict[str, float]:
    controller = make_controller(ControllerConfig(name=name, params=params))
    result = run_episode(controller, scenario, params)
    if result.status != "ok":
        raise RuntimeError(f"validation reference {name} failed on {scenario.name}: {result.error}")
    return score_episode(result.trajectory, scenario, params)


def _compute_reference(args: tuple[PlantParameters, Scenario, bool]) -> DayReference:
    params, scenario, bound = args
    reference = _adjusted_cost(REFERENCE_CONTROLLER, params, scenario)
    bound_cost = _adjusted_cost(BOUND_CONTROLLER, params, scenario)["adjusted_cost"] if bound else math.nan
    return DayReference(scenario.name, scenario.content_hash, reference["adjusted_cost"], reference["energy_mwh"],
                        reference["mean_abs_price"], bound_cost)


def default_cache_dir(store_path: str | Path | None = None) -> Path:
    """$ASU_BENCH_CACHE/validation, else cache/validation beside the result store, else results/cache/validation."""
    env = os.environ.get("ASU_BENCH_CACHE")
    if env:
        return Path(env) / "validation"
    base = Path(store_path).resolve().parent / "cache" if store_path else Path("results") / "cache"
    return base / "validation"


def day_references(params: PlantParameters, scenarios: Sequence[Scenario], bound: bool = True,
                   cache_dir: str | Path | None = None, jobs: int = 1) -> list[DayReference]:
    """References of each day, from the disk cache or computed (in ``jobs`` processes) and cached."""
    directory = Path(cache_dir) if cache_dir else default_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    files = [_cache_file(directory, params, s, bound) for s in scenarios]
    todo = [(params, s, bound) for s, f in zip(scenarios, files, strict=True) if not f.is_file()]
    if todo:
        if jobs > 1 and len(todo) > 1:
            with ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as pool:
                computed = list(pool.map(_compute_reference, todo))
        else:
            computed = [_compute_reference(job) for job in todo]
        for (_, scenario, _), reference in zip(todo, computed, strict=True):
            _cache_file(directory, params, scenario, bound).write_text(json.dumps(asdict(reference)))
    return [DayReference(**json.loads(f.read_text())) for f in files]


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
               references: Sequence[DayReference],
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
