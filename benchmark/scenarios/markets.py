"""The bundled markets: each a price column of a file in `benchmark/data/prices/` (see the README there).

`MARKETS` registers them by name (`DEFAULT_MARKET` is the one the unprefixed set names refer to); `market_days`
parses a market's file once per process into its complete days, and `load_market_scenarios` turns a date range of
them into scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd

from benchmark.scenarios.days import DailyPrices, daily_grid, scenario_for_day
from benchmark.scenarios.scenario import Scenario

PRICE_DIR = Path(__file__).parent.parent / "data" / "prices"
DEFAULT_MARKET = "epex_da"


@dataclass(frozen=True)
class Market:
    """A bundled price series: `column` of `file` in `PRICE_DIR`, in `currency`/MWh."""

    name: str
    file: str
    column: str
    currency: str
    resolution_minutes: int
    description: str = ""


MARKETS: dict[str, Market] = {
    m.name: m
    for m in (
        Market("epex_da", "epex_day_ahead_hourly.csv", "price_eur_per_mwh", "EUR", 60, "EPEX Spot day-ahead"),
        Market("epex_id3", "epex_id3_hourly.csv", "price_eur_per_mwh", "EUR", 60, "EPEX Spot intraday ID3"),
        Market(
            "belgium_da", "belgium_day_ahead_hourly.csv", "price_eur_per_mwh", "EUR", 60, "Belgian day-ahead"
        ),
        Market(
            "ercot_dam", "ercot_hb_south_15min.csv", "dam_usd_per_mwh", "USD", 15, "ERCOT HB_SOUTH day-ahead"
        ),
        Market(
            "ercot_rtm", "ercot_hb_south_15min.csv", "rtm_usd_per_mwh", "USD", 15, "ERCOT HB_SOUTH real-time"
        ),
    )
}


def get_market(name: str) -> Market:
    """The registered market `name`; ValueError listing the valid names otherwise."""
    try:
        return MARKETS[name]
    except KeyError:
        raise ValueError(f"unknown market {name!r}; valid markets: {', '.join(MARKETS)}") from None


@cache
def market_days(market: str) -> DailyPrices:
    """Complete days of a bundled market series (parsed once per process)."""
    spec = get_market(market)
    frame = pd.read_csv(PRICE_DIR / spec.file, usecols=["timestamp", spec.column])
    stamps = pd.to_datetime(frame["timestamp"], format="%Y-%m-%dT%H:%M").to_numpy(dtype="datetime64[m]")
    return daily_grid(stamps, frame[spec.column].to_numpy(dtype=np.float64), spec.resolution_minutes)


def load_market_scenarios(market: str, start: date | None = None, end: date | None = None) -> list[Scenario]:
    """Every complete day of a bundled market in [start, end] (inclusive), in date order."""
    daily = market_days(market)
    currency = MARKETS[market].currency
    return [
        scenario_for_day(market, currency, daily, day)
        for day in sorted(daily)
        if (start is None or day >= start) and (end is None or day <= end)
    ]
