"""Statistics across days and seeds: the one estimator every row of every table uses.

The unit of evidence is the day. Seeds of one controller on one day share that day's prices (and, with a perfect
forecast, the very same scenario), so they are not independent draws: a day on which everybody does well lifts
all its seeds together. Treating a day's five seeds as five observations would count that day five times and
make intervals about sqrt(5) times too narrow. Hence, for every controller alike:

1. average each day over its seeds (per-day seed means), so a day weighs the same whether it has 1 seed or 5;
2. across days, the interquartile mean (IQM: robust to a few freak days, yet uses more data than the median);
3. a stratified bootstrap CI: days are resampled with replacement and, within each drawn day, its seeds are
   resampled, so both the day-to-day and the seed-to-seed spread enter the interval;
4. CIs only with at least ``MIN_DAYS_FOR_CI`` days: a percentile interval from a handful of days is mostly
   noise, so below that the interval is NaN and a note says why.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

MIN_DAYS_FOR_CI = 10
DEFAULT_AGGREGATE_KPIS = ("cost", "adjusted_cost", "savings_pct", "gap_pct", "capture_pct")
# Columns ``aggregate`` needs besides the KPIs: the day key and what ``pooled_savings_pct`` and the opportunity
# counts are computed from (``derive_relative_kpis`` adds the reference columns).
_POOLED_COLUMNS = ("reference_cost", "reference_energy_mwh", "mean_abs_price", "adjusted_cost", "no_opportunity",
                   "electricity_saving")
# Upper bound on resample × day × seed draws held in memory at once (float64: 16 MB).
_MAX_DRAWS_PER_CHUNK = 2_000_000


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (robust, yet uses more data than the median)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(_iqm_along(v)) if v.size else float("nan")


def _iqm_along(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """The mean of the middle 50 % along ``axis``: ``scipy.stats.trim_mean(values, 0.25, axis)`` by the same NumPy
    operations (a partition at the cuts, then the mean between them), so to the bit, without importing
    scipy.stats, which is most of a second of `show` (tests/test_metrics.py compares the two)."""
    n = values.shape[axis]
    low = int(0.25 * n)
    parted = np.partition(values, (low, n - low - 1), axis)
    middle = [slice(None)] * parted.ndim
    middle[axis] = slice(low, n - low)
    return np.mean(parted[tuple(middle)], axis=axis)


def iqm_interval(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """(IQM, low, high): percentile bootstrap of the IQM over independent values (e.g. seeds of one curve point).

    Fewer than two values give NaN bounds (no spread to resample); identical values give a zero-width interval.
    Not for values that share a day: use ``bootstrap_ci`` for those.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    point = iqm(v)
    if v.size < 2:
        return point, float("nan"), float("nan")
    if np.ptp(v) == 0.0:
        return point, point, point
    import scipy.stats  # here, not at the top: the KPI tables need none of its second of import

    res = scipy.stats.bootstrap((v,), _iqm_along, n_resamples=n_resamples, confidence_level=confidence,
                                method="percentile", random_state=np.random.default_rng(seed), vectorized=True)
    return point, float(res.confidence_interval.low), float(res.confidence_interval.high)


def _finite_groups(values_by_day: Mapping[object, Sequence[float]]) -> list[np.ndarray]:
    """Each day's finite values; days without any are dropped (they carry no information about the KPI)."""
    groups = [np.asarray(v, dtype=float) for v in values_by_day.values()]
    groups = [g[np.isfinite(g)] for g in groups]
    return [g for g in groups if g.size]


def day_means(values_by_day: Mapping[object, Sequence[float]]) -> np.ndarray:
    """Per-day seed means (non-finite values ignored; a day with none is left out)."""
    return np.array([g.mean() for g in _finite_groups(values_by_day)], dtype=float)


def bootstrap_ci(
    values_by_day: Mapping[object, Sequence[float]],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
    min_days: int = MIN_DAYS_FOR_CI,
    statistic: Callable[..., np.ndarray] | None = None,
) -> tuple[float, float]:
    """Stratified percentile-bootstrap CI of the IQM (or ``statistic(values, axis=-1)``, e.g. ``np.mean``)
    across days of the per-day seed means.

    Each resample draws the days with replacement (a day's seeds stay together: they share its prices, so days,
    not cells, are the independent unit) and, within each drawn day, that day's seeds with replacement (as many
    as it has); the statistic is the IQM over the drawn days of their resampled seed means. Deterministic
    controllers (one value a day) reduce to an ordinary bootstrap over days. NaN bounds with fewer than
    ``min_days`` days holding a finite value; all-identical values give a zero-width interval.
    """
    groups = _finite_groups(values_by_day)
    if len(groups) < max(2, min_days):
        return float("nan"), float("nan")
    pooled = np.concatenate(groups)
    if np.ptp(pooled) == 0.0:  # nothing varies: skip resampling, whose float means could wobble in the last bit
        value = float(pooled[0])
        return value, value
    n_days, width = len(groups), max(g.size for g in groups)
    sizes = np.array([g.size for g in groups])
    table = np.zeros((n_days, width))
    for i, g in enumerate(groups):
        table[i, : g.size] = g
    rng = np.random.default_rng(seed)
    stats = np.empty(n_resamples)
    chunk = max(1, _MAX_DRAWS_PER_CHUNK // (n_days * width))
    for start in range(0, n_resamples, chunk):
        b = min(chunk, n_resamples - start)
        days = rng.integers(0, n_days, size=(b, n_days))
        n_seeds = sizes[days]  # (b, n_days): a drawn day resamples as many seeds as it has
        # Seed draws are uniform over each day's own seeds; draws beyond its count are masked out of the mean.
        draws = (rng.random((b, n_days, width)) * n_seeds[..., None]).astype(np.intp)
        values = np.take(table, days[..., None] * width + draws)  # flat gather: cheaper than 2-D fancy indexing
        used = np.arange(width) < n_seeds[..., None]
        means = np.where(used, values, 0.0).sum(axis=-1) / n_seeds
        stats[start : start + b] = (statistic or _iqm_along)(means, axis=-1)
    alpha = 1.0 - confidence
    low, high = np.quantile(stats, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(low), float(high)


def _opportunity_counts(cells: pd.DataFrame) -> tuple[int, int]:
    """(days with opportunity, days without) among the days of ``cells``; days with an unknown bound in neither.

    With noisy forecasts a day's seeds have their own scenario (and bound); a day counts as without opportunity
    when any of its seeds has none, because its capture is then not defined for every seed.
    """
    with_opp = without = 0
    for _, g in cells.groupby("scenario"):
        flags = g["no_opportunity"].dropna().astype(bool)
        if flags.empty:
            continue
        if flags.any():
            without += 1
        else:
            with_opp += 1
    return with_opp, without


def _pooled_savings(cells: pd.DataFrame) -> dict[str, float]:
    """The pooled saving and who paid for it, in % of the money at stake:

    - pooled_savings_pct = 100 · Σ_days (reference_cost − seed-mean adjusted_cost) / Σ_days (reference energy ·
      mean |price|);
    - pooled_electricity_pct = the same of electricity_saving (reference electricity − electricity);
    - pooled_inventory_pct = the rest: what the end-of-day inventories were valued at (less the reference's own,
      which ends on target), so the two parts add up to the saving.

    The ratio of sums weighs days by their size (energy · price level), so it answers "how much of the money at
    stake was saved", which the IQM of per-day percentages does not; days missing a term of the saving are left
    out, and the parts are NaN when a day lacks its electricity saving (a store without the reference's cost).
    """
    per_cell = pd.DataFrame({
        "scenario": cells["scenario"],
        "saved": cells["reference_cost"].astype(float) - cells["adjusted_cost"].astype(float),
        "electricity": cells["electricity_saving"].astype(float),
        "scale": cells["reference_energy_mwh"].astype(float) * cells["mean_abs_price"].astype(float),
    })
    per_day = per_cell.groupby("scenario")[["saved", "electricity", "scale"]].mean().dropna(subset=["saved", "scale"])
    total_scale = float(per_day["scale"].sum())
    if per_day.empty or total_scale <= 0.0:
        return dict.fromkeys(("pooled_savings_pct", "pooled_electricity_pct", "pooled_inventory_pct"), float("nan"))
    saved = float(per_day["saved"].sum())
    electricity = float(per_day["electricity"].sum(min_count=len(per_day)))
    return {"pooled_savings_pct": 100.0 * saved / total_scale,
            "pooled_electricity_pct": 100.0 * electricity / total_scale,
            "pooled_inventory_pct": 100.0 * (saved - electricity) / total_scale}


def aggregate(
    table: pd.DataFrame,
    kpis: Sequence[str] = DEFAULT_AGGREGATE_KPIS,
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> pd.DataFrame:
    """One row per controller (ok cells only): per KPI the median and IQM across days of the per-day seed means,
    a stratified bootstrap CI (see the module docstring), the number of days with a finite value, and a note when
    there are too few days for a CI; plus ``pooled_savings_pct`` (with its ``pooled_electricity_pct`` and
    ``pooled_inventory_pct`` parts), ``days``, ``days_with_opportunity`` and
    ``no_opportunity_days``.

    ``table`` is a KPI table after ``derive_relative_kpis`` (one row per cell, the day key is ``scenario``).
    Columns ``<kpi>_median``, ``<kpi>_iqm``, ``<kpi>_ci_low``, ``<kpi>_ci_high``, ``<kpi>_n_days`` and
    ``<kpi>_ci_note`` ("" when the CI was computed, "n < 10" when fewer days had a finite value).
    """
    needed = ("controller", "scenario", "seed", "status", *kpis, *_POOLED_COLUMNS)
    missing = [c for c in dict.fromkeys(needed) if c not in table]
    if missing:
        raise KeyError(f"aggregate needs columns {missing}; pass the table through derive_relative_kpis first")
    rows = []
    ok = table[table["status"] == "ok"]
    for controller, cells in ok.groupby("controller"):
        with_opp, without = _opportunity_counts(cells)
        row: dict[str, object] = {
            "controller": controller,
            "days": cells["scenario"].nunique(),
            "seeds": cells["seed"].nunique(),
            "cells": len(cells),
            "failed_cells": int((table[table["controller"] == controller]["status"] != "ok").sum()),
            "days_with_opportunity": with_opp,
            "no_opportunity_days": without,
            **_pooled_savings(cells),
        }
        for kpi in kpis:
            by_day = {day: g[kpi].to_numpy(dtype=float) for day, g in cells.groupby("scenario")}
            means = day_means(by_day)
            low, high = bootstrap_ci(by_day, confidence, n_resamples, seed)
            row[f"{kpi}_median"] = float(np.median(means)) if means.size else float("nan")
            row[f"{kpi}_iqm"] = iqm(means)
            row[f"{kpi}_ci_low"] = low
            row[f"{kpi}_ci_high"] = high
            row[f"{kpi}_n_days"] = int(means.size)
            row[f"{kpi}_ci_note"] = "" if means.size >= MIN_DAYS_FOR_CI else f"n < {MIN_DAYS_FOR_CI}"
        rows.append(row)
    return pd.DataFrame(rows)
