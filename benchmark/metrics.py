"""KPIs as pure functions of plant trajectories; statistics across days and seeds.

Nothing here knows which controller produced a trajectory: every method is scored by the same code from what the
plant did (the BOPTEST principle).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import scipy.stats

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL

# Per-cell KPI names in export order (the README's data contract).
KPI_COLUMNS = (
    "cost",
    "savings_pct",
    "gap_pct",
    "energy_mwh",
    "terminal_dev_mol",
    "terminal_dev_pct",
    *(f"viol_{c.name}_{kind}" for c in PATH_CONSTRAINTS for kind in ("integral", "max", "time_s")),
    "solve_p50_s",
    "solve_p95_s",
    "solver_failures",
)
EXTRA_KPI_COLUMNS = ("solve_max_s", "power_price_corr", "n_steps")


def cost(trajectory: pd.DataFrame) -> float:
    """Electricity cost of the day [currency]."""
    return float(trajectory["step_cost"].sum())


def energy_mwh(trajectory: pd.DataFrame, dt_s: float) -> float:
    return float(trajectory["p_net_w"].sum() * dt_s / 3.6e9)


def savings_pct(cost_value: float, reference_cost: float) -> float:
    """Saving relative to the reference [%]; positive = cheaper. Uses |reference| so negative-price days work."""
    if reference_cost == 0.0:
        return float("nan")
    return 100.0 * (reference_cost - cost_value) / abs(reference_cost)


def gap_pct(cost_value: float, best_cost: float) -> float:
    """Excess cost over the best known cost [%]; 0 for the best controller."""
    if best_cost == 0.0:
        return float("nan")
    return 100.0 * (cost_value - best_cost) / abs(best_cost)


# An interval counts towards time in violation only beyond this fraction of the constraint's range: an optimiser
# that plans exactly on a bound lands a hair outside it on the simulated plant (collocation vs IDAS, ~1e-4 K on
# ΔT_IRC), which is not a violation an operator would see. Integral and maximum stay exact.
VIOLATION_TIME_TOLERANCE = 1e-3


def violation_kpis(trajectory: pd.DataFrame, dt_s: float) -> dict[str, float]:
    """Integral [unit·s], maximum [unit] and time in violation [s] of each path constraint.

    Constraints are checked on the state at the end of every interval (the sampled plant the controllers see).
    """
    kpis = {}
    for c in PATH_CONSTRAINTS:
        v = c.violation(trajectory[c.output].to_numpy())
        kpis[f"viol_{c.name}_integral"] = float(v.sum() * dt_s)
        kpis[f"viol_{c.name}_max"] = float(v.max(initial=0.0))
        threshold = VIOLATION_TIME_TOLERANCE * (c.upper - c.lower)
        kpis[f"viol_{c.name}_time_s"] = float(np.count_nonzero(v > threshold) * dt_s)
    return kpis


def terminal_deviation(trajectory: pd.DataFrame, target_mol: float = TERMINAL_TANK_MOL) -> tuple[float, float]:
    """Signed end-of-day tank deviation from the target [mol, %]."""
    dev = float(trajectory["n_tank_mol"].iloc[-1]) - target_mol
    return dev, 100.0 * dev / target_mol


def solve_time_kpis(trajectory: pd.DataFrame) -> dict[str, float]:
    t = trajectory["solve_time_s"].to_numpy(dtype=float)
    return {
        "solve_p50_s": float(np.percentile(t, 50)),
        "solve_p95_s": float(np.percentile(t, 95)),
        "solve_max_s": float(t.max()),
        "solver_failures": int(trajectory["solver_failed"].astype(bool).sum()),
    }


def power_price_correlation(trajectory: pd.DataFrame) -> float:
    """Pearson correlation of net power with price; < 0 means load was shifted away from high prices."""
    p, w = trajectory["price"].to_numpy(float), trajectory["p_net_w"].to_numpy(float)
    if np.std(p) == 0.0 or np.std(w) < 1e-9 * max(1.0, abs(np.mean(w))):
        return 0.0
    return float(np.corrcoef(p, w)[0, 1])


def cell_kpis(trajectory: pd.DataFrame, dt_s: float, reference_cost: float | None) -> dict[str, float]:
    """All per-cell KPIs of one complete day; ``gap_pct`` needs other cells and is filled in by kpi_table."""
    c = cost(trajectory)
    dev_mol, dev_pct = terminal_deviation(trajectory)
    kpis = {
        "cost": c,
        "savings_pct": savings_pct(c, reference_cost) if reference_cost is not None else float("nan"),
        "gap_pct": float("nan"),
        "energy_mwh": energy_mwh(trajectory, dt_s),
        "terminal_dev_mol": dev_mol,
        "terminal_dev_pct": dev_pct,
        **violation_kpis(trajectory, dt_s),
        **solve_time_kpis(trajectory),
        "power_price_corr": power_price_correlation(trajectory),
        "n_steps": len(trajectory),
    }
    return kpis


def add_gaps(table: pd.DataFrame, reference_controller: str = "enmpc") -> pd.DataFrame:
    """Fill ``gap_pct`` against the best known cost of each scenario and flag suspicious days.

    The best known cost is the perfect-information controller's (eNMPC) when it has an ok cell on that scenario,
    else the lowest cost any controller reached. A controller that beats eNMPC on a day flags that day
    ``suspicious`` (the bound should not be beatable: either the NLP stopped at a poor local optimum or the other
    controller exploited a model/plant difference).
    """
    out = table.copy()
    out["gap_pct"] = np.nan
    out["suspicious"] = False
    ok = out["status"] == "ok"
    for _, rows in out[ok].groupby("scenario"):
        ref_rows = rows[rows["controller"] == reference_controller]
        best = ref_rows["cost"].min() if len(ref_rows) else rows["cost"].min()
        idx = rows.index
        out.loc[idx, "gap_pct"] = [gap_pct(c, best) for c in rows["cost"]]
        if len(ref_rows):
            tol = 1e-6 * max(1.0, abs(best))
            beaten = (rows["controller"] != reference_controller) & (rows["cost"] < best - tol)
            if beaten.any():
                out.loc[idx, "suspicious"] = True
    return out


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (robust, yet uses more data than the median)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(scipy.stats.trim_mean(v, 0.25)) if v.size else float("nan")


def _iqm_along(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return scipy.stats.trim_mean(values, 0.25, axis=axis)


def iqm_interval(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """(IQM, low, high): percentile bootstrap of the IQM over independent values (e.g. seeds of one curve point).

    Fewer than two values give NaN bounds (no spread to resample); identical values give a zero-width interval.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    point = iqm(v)
    if v.size < 2:
        return point, float("nan"), float("nan")
    if np.ptp(v) == 0.0:
        return point, point, point
    res = scipy.stats.bootstrap((v,), _iqm_along, n_resamples=n_resamples, confidence_level=confidence,
                                method="percentile", random_state=np.random.default_rng(seed), vectorized=True)
    return point, float(res.confidence_interval.low), float(res.confidence_interval.high)


def bootstrap_ci(
    values_by_day: Mapping[object, Sequence[float]],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Two-stage bootstrap confidence interval of the IQM over days and seeds.

    Days are resampled with replacement (a day's seeds stay together: they share the day's prices, so they are not
    independent), and within each drawn day its seeds are resampled (stratified by day). Deterministic
    controllers have one value a day and reduce to an ordinary bootstrap over days. Percentile intervals via
    ``scipy.stats.bootstrap``, vectorised over resamples.
    """
    groups = [np.asarray(v, dtype=float) for v in values_by_day.values()]
    groups = [g[np.isfinite(g)] for g in groups]
    groups = [g for g in groups if g.size]
    if not groups:
        return float("nan"), float("nan")
    pooled = np.concatenate(groups)
    if pooled.size == 1 or np.ptp(pooled) == 0.0:
        value = iqm(pooled)
        return value, value
    if len(groups) == 1:  # one day: only the seeds vary
        low, high = iqm_interval(groups[0], confidence, n_resamples, seed)[1:]
        return low, high
    rng = np.random.default_rng(seed)
    # Days with fewer seeds (a failed cell) are padded by resampling their own values, so every day weighs the same.
    width = max(g.size for g in groups)
    table = np.stack([g if g.size == width else rng.choice(g, size=width) for g in groups])
    sizes = np.array([g.size for g in groups])

    def statistic(day_indices: np.ndarray, axis: int = -1) -> np.ndarray:
        idx = np.asarray(day_indices, dtype=int)
        seed_draws = (rng.random((*idx.shape, width)) * sizes[idx][..., None]).astype(int)
        values = table[idx[..., None], seed_draws]
        return _iqm_along(values.reshape(*idx.shape[:-1], -1))

    res = scipy.stats.bootstrap((np.arange(len(groups)),), statistic, n_resamples=n_resamples,
                                confidence_level=confidence, method="percentile", random_state=rng, vectorized=True)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def aggregate(table: pd.DataFrame, kpis: Sequence[str] = ("cost", "savings_pct", "gap_pct")) -> pd.DataFrame:
    """Median, IQM and 95 % CI of each KPI per controller, across days and seeds (ok cells only)."""
    rows = []
    ok = table[table["status"] == "ok"]
    for controller, cells in ok.groupby("controller"):
        row: dict[str, object] = {
            "controller": controller,
            "days": cells["scenario"].nunique(),
            "seeds": cells["seed"].nunique(),
            "cells": len(cells),
            "failed_cells": int((table[table["controller"] == controller]["status"] != "ok").sum()),
        }
        for kpi in kpis:
            by_day = {day: g[kpi].to_numpy() for day, g in cells.groupby("scenario")}
            low, high = bootstrap_ci(by_day)
            vals = cells[kpi].to_numpy(dtype=float)
            row[f"{kpi}_median"] = float(np.nanmedian(vals)) if np.isfinite(vals).any() else float("nan")
            row[f"{kpi}_iqm"] = iqm(vals)
            row[f"{kpi}_ci_low"] = low
            row[f"{kpi}_ci_high"] = high
        rows.append(row)
    return pd.DataFrame(rows)
