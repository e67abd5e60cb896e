"""The days of a run and what there is to gain on them: each scenario's market, day type and currency, its
opportunity (reference − bound adjusted cost) and whether capture is defined on it (`day_opportunities`). Capture
is defined only where the bound saves a meaningful amount against the reference
(``benchmark.metrics.derive_relative_kpis``); on the other days no method can gain much, which is a property of the
day, not of a controller, so they are shown as such and left out of the capture statistics."""

from __future__ import annotations

import math

import pandas as pd

from benchmark.scenarios import day_type_of
from reports.style import market_currency

NO_DAY_TYPE = "no day type"  # a scenario without a bundled day type (a user price file, a non-test day)

# Per-day status in the strip, in display order of the rows that have no capture.
OPPORTUNITY, NO_OPPORTUNITY, NO_BOUND, NO_RESULT = "opportunity", "no opportunity", "no bound", "no finished cell"


def market_of(scenario: str) -> str:
    """The market of a scenario name (``epex_da/2024-07-07`` -> ``epex_da``); the name itself without a slash."""
    return scenario.split("/", 1)[0]


def date_of(scenario: str) -> str:
    return scenario.rsplit("/", 1)[-1]


def ok_cells(table: pd.DataFrame) -> pd.DataFrame:
    return table[table["status"] == "ok"]


def day_opportunities(table: pd.DataFrame) -> pd.DataFrame:
    """One row per scenario of the run: market, day type, currency, the opportunity and the day's status.

    ``opportunity`` = reference − bound adjusted cost [the market's currency per day], the mean over the day's
    seeds (with noisy forecasts each seed has its own bound). ``status``: "opportunity" (capture defined),
    "no opportunity" (the bound saves too little on some seed of the day, as `benchmark.metrics.aggregate`
    counts it), "no bound" (no bound cell finished on the day) or "no finished cell" (no ok cell to judge by).
    Sorted by opportunity, largest first; days without a known opportunity last.
    """
    rows = []
    for scenario, cells in table.groupby("scenario", sort=True):
        per_seed = (cells["reference_cost"].astype(float) - cells["bound_cost"].astype(float)).groupby(
            cells["seed"]
        ).mean()
        opportunity = float(per_seed.mean()) if per_seed.notna().any() else math.nan
        flags = ok_cells(cells)["no_opportunity"].dropna().astype(bool)
        if not math.isfinite(opportunity):
            status = NO_BOUND
        elif flags.empty:
            status = NO_RESULT
        else:
            status = NO_OPPORTUNITY if flags.any() else OPPORTUNITY
        market = market_of(str(scenario))
        rows.append(
            {
                "scenario": scenario,
                "market": market,
                "day_type": day_type_of(str(scenario)) or NO_DAY_TYPE,
                "currency": market_currency(market),
                "opportunity": opportunity,
                "status": status,
            }
        )
    frame = pd.DataFrame(rows, columns=["scenario", "market", "day_type", "currency", "opportunity", "status"])
    frame["_known"] = frame["opportunity"].notna()
    frame = frame.sort_values(["_known", "opportunity", "scenario"], ascending=[False, False, True], kind="stable")
    return frame.drop(columns="_known").set_index("scenario")
