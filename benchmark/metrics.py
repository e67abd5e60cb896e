"""KPIs as pure functions of plant trajectories, and the KPIs derived from them against each day's references.

Nothing here knows which controller produced a trajectory: every method is scored by the same code from what the
plant did (the BOPTEST principle). Per-cell KPIs (``cell_kpis``) depend on the cell's trajectory alone and are
stored with it; KPIs relative to other cells of the day (savings, capture, gap) are derived when a table is read
(``derive_relative_kpis``), never frozen into a cell, so a better bound or a new reference re-scores old cells.
Statistics across days and seeds live in ``benchmark.statistics`` (re-exported here).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.statistics import (  # re-exported: agents/ and reports/ import them from here
    DEFAULT_AGGREGATE_KPIS,
    MIN_DAYS_FOR_CI,
    aggregate,
    bootstrap_ci,
    day_means,
    iqm,
    iqm_interval,
)
from benchmark.units import J_PER_MWH

__all__ = [
    "CELL_KPI_COLUMNS", "DEFAULT_AGGREGATE_KPIS", "DERIVED_KPI_COLUMNS", "EXTRA_KPI_COLUMNS", "INVENTORY_PRICES",
    "KPI_COLUMNS", "MIN_DAYS_FOR_CI", "OPPORTUNITY_MIN_ABS", "OPPORTUNITY_MIN_FRACTION", "REFERENCE_COLUMNS",
    "InventoryRates", "aggregate", "bootstrap_ci", "cell_kpis", "cost", "day_means", "derive_relative_kpis",
    "energy_mwh", "inventory_price", "inventory_value", "iqm", "iqm_interval", "power_price_correlation",
    "solve_time_kpis", "terminal_deviation", "violation_kpis",
]

# KPI names in export order. KPI_COLUMNS is the README's data contract (order fixed); extras follow.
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
EXTRA_KPI_COLUMNS = (
    "solve_max_s",
    "power_price_corr",
    "n_steps",
    "adjusted_cost",
    "capture_pct",
    "savings_vs_nominal_pct",
    "opportunity",
    "no_opportunity",
    "terminal_sump_dev_mol",
    "n_solves",
    "n_lookups",
    "mean_price",
    "mean_abs_price",
    "electricity_saving",
    "inventory_value",
    "inventory_price",
)
# Relative to the day's references (derive_relative_kpis); everything else is per cell (cell_kpis).
DERIVED_KPI_COLUMNS = ("savings_pct", "gap_pct", "capture_pct", "savings_vs_nominal_pct", "opportunity",
                       "no_opportunity", "electricity_saving")
CELL_KPI_COLUMNS = tuple(c for c in (*KPI_COLUMNS, *EXTRA_KPI_COLUMNS) if c not in DERIVED_KPI_COLUMNS)
# One row per scenario_hash in the ``references`` frame of derive_relative_kpis; copied onto each cell's row.
REFERENCE_COLUMNS = ("reference_cost", "nominal_cost", "bound_cost", "reference_energy_mwh",
                     "reference_electricity_cost")
_REQUIRED_REFERENCE_COLUMNS = ("reference_cost", "reference_energy_mwh")

# A day has no opportunity when the bound saves less than this against the reference: below it, capture would
# divide by noise (a bound that saves 0.3 € would turn a 0.1 € difference into 30 points of capture). Relative
# part: 0.5 % of the reference's energy valued at the day's mean |price|; absolute floor: 1 currency unit.
OPPORTUNITY_MIN_ABS = 1.0
OPPORTUNITY_MIN_FRACTION = 0.005
# A non-bound cell is below the bound only by more than this (relative, at least absolute 1e-6): solver noise.
BOUND_TOLERANCE = 1e-6


def cost(trajectory: pd.DataFrame) -> float:
    """Electricity cost of the day [currency]."""
    return float(trajectory["step_cost"].sum())


def energy_mwh(trajectory: pd.DataFrame, dt_s: float) -> float:
    return float(trajectory["p_net_w"].sum() * dt_s / J_PER_MWH)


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


INVENTORY_PRICES = ("mean", "median")


@dataclass(frozen=True)
class InventoryRates:
    """The energies [J/mol] at which an end-of-day inventory is valued, from the plant (docs/plant.md §5d).

    A surplus is credited at what drawing it down saves tomorrow, a shortfall charged at what making it up costs:
    for the tank d P_net / d production below and above demand at the economic steady state (above demand the
    liquefier runs, so a shortfall costs about twice what a surplus saves); for the column sump the extra or saved
    energy of a flat-price day that starts off its holdup and returns it.
    """

    tank_surplus_j_per_mol: float
    tank_shortfall_j_per_mol: float
    sump_surplus_j_per_mol: float
    sump_shortfall_j_per_mol: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{f.name} must be a finite energy >= 0, got {value!r}")


def inventory_price(prices: np.ndarray, statistic: str = "mean") -> float:
    """The price [currency/MWh] an end-of-day inventory is valued at: a statistic of the day's prices.

    "mean" (the default): tomorrow's make-up or draw-down is spread over an average hour, and the day's mean is the
    price of a flat schedule; "median" is the same for a day whose mean a few spikes dominate.
    """
    if statistic == "mean":
        return float(np.mean(prices))
    if statistic == "median":
        return float(np.median(prices))
    raise ValueError(f"unknown inventory price statistic {statistic!r}; valid: {', '.join(INVENTORY_PRICES)}")


def _deviation_energy(dev_mol: float, surplus_j_per_mol: float, shortfall_j_per_mol: float) -> float:
    """Energy [J] a deviation saves tomorrow (negative: what making it up costs)."""
    return dev_mol * (surplus_j_per_mol if dev_mol > 0.0 else shortfall_j_per_mol)


def inventory_value(tank_dev_mol: float, sump_dev_mol: float, rates: InventoryRates, price: float) -> float:
    """What the day's end-of-day inventory is worth [currency]: positive for a surplus, negative for a shortfall.

        value = price / 3.6e9 · (h_T · (e_T+ if h_T > 0 else e_T−) + h_S · (e_S+ if h_S > 0 else e_S−))

    h_T = tank at the end − TERMINAL_TANK_MOL and h_S = sump holdup at the end − at the start [mol], e± the
    surplus / shortfall rates of ``rates`` [J/mol], price the day's ``inventory_price`` [currency/MWh]. It is
    continuous at zero deviation (ending on target is worth nothing) and, at a positive price, convex in each
    deviation (a mol short costs more than a mol over is worth), so the bound can optimise it exactly.
    """
    energy = (_deviation_energy(tank_dev_mol, rates.tank_surplus_j_per_mol, rates.tank_shortfall_j_per_mol)
              + _deviation_energy(sump_dev_mol, rates.sump_surplus_j_per_mol, rates.sump_shortfall_j_per_mol))
    if energy == 0.0:  # ending on target: no 0 · inf = NaN from a degenerate price
        return 0.0
    return energy * price / J_PER_MWH


def _flags(column: pd.Series, missing: bool) -> np.ndarray:
    """A 0/1/bool/None/NaN column as bools, ``missing`` for None/NaN (stores hold them as nullable integers)."""
    return np.array([missing if pd.isna(v) else bool(v) for v in column], dtype=bool)


def solve_time_kpis(trajectory: pd.DataFrame) -> dict[str, float]:
    """Decision-time percentiles over the decisions that solved something, and the solve/look-up counts.

    A controller that re-plans every fourth interval and looks its plan up in between would otherwise report the
    look-up's microseconds as its median. Rows whose ``solved`` is missing (stores written before the column
    existed) count as solved, which is what every decision was then assumed to be.
    """
    t = trajectory["solve_time_s"].to_numpy(dtype=float)
    solved = _flags(trajectory["solved"], missing=True) if "solved" in trajectory else np.ones(t.size, dtype=bool)
    ts = t[solved]
    nan = float("nan")
    return {
        "solve_p50_s": float(np.percentile(ts, 50)) if ts.size else nan,
        "solve_p95_s": float(np.percentile(ts, 95)) if ts.size else nan,
        "solve_max_s": float(ts.max()) if ts.size else nan,
        "solver_failures": int(_flags(trajectory["solver_failed"], missing=False).sum()),
        "n_solves": int(solved.sum()),
        "n_lookups": int((~solved).sum()),
    }


def power_price_correlation(trajectory: pd.DataFrame) -> float:
    """Pearson correlation of net power with price; < 0 means load was shifted away from high prices."""
    p, w = trajectory["price"].to_numpy(float), trajectory["p_net_w"].to_numpy(float)
    if np.std(p) == 0.0 or np.std(w) < 1e-9 * max(1.0, abs(np.mean(w))):
        return 0.0
    return float(np.corrcoef(p, w)[0, 1])


def cell_kpis(trajectory: pd.DataFrame, dt_s: float, *, rates: InventoryRates, initial_sump_mol: float,
              price_statistic: str = "mean") -> dict[str, float]:
    """All per-cell KPIs (CELL_KPI_COLUMNS) of one complete day.

    ``rates`` value the end-of-day inventories (`inventory_value`) at the day's ``price_statistic`` of its prices;
    ``initial_sump_mol`` is the sump holdup the day started from, the sump's target. Keyword-only: a silent
    mix-up of the numbers would misprice every cell.
    """
    c = cost(trajectory)
    dev_mol, dev_pct = terminal_deviation(trajectory)
    sump_dev = float(trajectory["sump_holdup_mol"].iloc[-1]) - initial_sump_mol
    prices = trajectory["price"].to_numpy(dtype=float)
    price = inventory_price(prices, price_statistic)
    value = inventory_value(dev_mol, sump_dev, rates, price)
    return {
        "cost": c,
        "energy_mwh": energy_mwh(trajectory, dt_s),
        "terminal_dev_mol": dev_mol,
        "terminal_dev_pct": dev_pct,
        **violation_kpis(trajectory, dt_s),
        **solve_time_kpis(trajectory),
        "power_price_corr": power_price_correlation(trajectory),
        "n_steps": len(trajectory),
        "adjusted_cost": c - value,
        "terminal_sump_dev_mol": sump_dev,
        "mean_price": float(prices.mean()),
        "mean_abs_price": float(np.abs(prices).mean()),
        "inventory_value": value,
        "inventory_price": price,
    }


def derive_relative_kpis(table: pd.DataFrame, references: pd.DataFrame) -> pd.DataFrame:
    """The KPI table with DERIVED_KPI_COLUMNS, REFERENCE_COLUMNS and ``suspicious`` (re)computed.

    ``table``: one row per cell with controller, scenario, scenario_hash, status, adjusted_cost and
    mean_abs_price. ``references``: indexed by scenario_hash, with reference_cost (adjusted cost of the economic
    steady state that day) and reference_energy_mwh, optionally nominal_cost (the seed's nominal steady state)
    and bound_cost (the run's perfect-information bound), reference_electricity_cost (the reference's cost before
    the inventory valuation); missing ones are NaN. Any derived column already in
    ``table`` (stores from before derivation frozen them into cells) is replaced.

    - savings_pct = 100 · (reference_cost − adjusted_cost) / (reference_energy_mwh · mean_abs_price): the saving
      as a share of the reference's energy valued at the day's mean |price|. On a day of positive prices and
      constant reference power this is the usual % of the reference cost, but it never divides by a near-zero
      or negative cost (a day of mostly negative prices). savings_vs_nominal_pct: the same against nominal_cost.
    - opportunity = reference_cost − bound_cost; no_opportunity = opportunity < max(OPPORTUNITY_MIN_ABS,
      OPPORTUNITY_MIN_FRACTION · reference_energy_mwh · mean_abs_price) (<NA> when the bound is missing).
    - capture_pct = 100 · (reference_cost − adjusted_cost) / opportunity on days with opportunity (reference 0,
      bound 100), gap_pct = 100 − capture_pct; both NaN on no-opportunity days and without a bound.
    - electricity_saving = reference_electricity_cost − cost: the part of the saving paid by the day's electricity
      (the rest, inventory_value, is what the end-of-day inventory was valued at).
    - suspicious: every cell of a day (scenario) on which some ok cell has adjusted_cost < bound_cost −
      BOUND_TOLERANCE · max(1, |bound_cost|), whichever controller played it (the bound's own cell equals
      bound_cost): the bound optimises the score itself, so either its NLP stopped at a poor local optimum or
      the cell exploited a model/plant difference.

    Cells that are not ok get NaN derived values (a partial day's cost is not comparable).
    """
    missing = [c for c in _REQUIRED_REFERENCE_COLUMNS if c not in references]
    if missing:
        raise KeyError(f"references lack columns {missing}")
    stale = [c for c in (*DERIVED_KPI_COLUMNS, *REFERENCE_COLUMNS, "suspicious") if c in table]
    out = table.drop(columns=stale).copy()
    refs = references.reindex(columns=list(REFERENCE_COLUMNS)).astype(float)
    joined = refs.reindex(out["scenario_hash"].to_numpy())  # a scenario without references: all NaN
    for col in REFERENCE_COLUMNS:
        out[col] = joined[col].to_numpy()

    ok = (out["status"] == "ok").to_numpy()
    adj = out["adjusted_cost"].to_numpy(dtype=float)
    ref, nominal, bound = (out[c].to_numpy() for c in ("reference_cost", "nominal_cost", "bound_cost"))
    money_at_stake = out["reference_energy_mwh"].to_numpy() * out["mean_abs_price"].to_numpy(dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        # A day of all-zero prices has nothing at stake: percentages of it are undefined, not infinite.
        scale = np.where(money_at_stake > 0.0, money_at_stake, np.nan)
        savings = 100.0 * (ref - adj) / scale
        savings_nominal = 100.0 * (nominal - adj) / scale
        opportunity = ref - bound
        threshold = np.maximum(OPPORTUNITY_MIN_ABS, OPPORTUNITY_MIN_FRACTION * money_at_stake)
        known = ok & np.isfinite(opportunity) & np.isfinite(threshold)
        has_opportunity = known & (opportunity >= threshold)
        # 100 · (x / opportunity), not (100 · x) / opportunity: the bound's own cell is then exactly 100.
        capture = np.where(has_opportunity, 100.0 * ((ref - adj) / opportunity), np.nan)
    nan = np.nan
    out["savings_pct"] = np.where(ok, savings, nan)
    out["gap_pct"] = 100.0 - capture
    out["capture_pct"] = capture
    out["savings_vs_nominal_pct"] = np.where(ok, savings_nominal, nan)
    out["opportunity"] = np.where(ok, opportunity, nan)
    out["no_opportunity"] = pd.array(np.where(known, ~has_opportunity, False), dtype="boolean")
    out.loc[~known, "no_opportunity"] = pd.NA
    out["electricity_saving"] = np.where(ok, out["reference_electricity_cost"].to_numpy() - out["cost"].to_numpy(
        dtype=float), nan)

    with np.errstate(invalid="ignore"):
        tolerance = BOUND_TOLERANCE * np.maximum(1.0, np.abs(bound))
        beats_bound = ok & (adj < bound - tolerance)
    out["suspicious"] = out["scenario"].isin(out.loc[beats_bound, "scenario"].unique())
    return out
