"""Cutting a price series into complete days on the 15-minute grid, and a day's scenario from its neighbours.

The series hold local clock time, so a daylight-saving day may repeat or skip an hour: a day is complete only with
exactly 24 hourly (or 96 quarter-hourly) distinct values on the regular grid, and incomplete days are dropped (a
repeated hour keeps its first value but still marks its day incomplete). Lookahead and previous day come from the
neighbouring days; where one is missing, the lookahead holds the day's own last 12 h and the previous day falls
back to the day itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import date, timedelta
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from benchmark.scenarios.scenario import LOOKAHEAD_STEPS, FloatArray, Scenario
from benchmark.units import STEPS_PER_DAY

MINUTES_PER_DAY = 24 * 60

DailyPrices = Mapping[date, FloatArray]


def daily_grid(timestamps: npt.ArrayLike, values: npt.ArrayLike, resolution_minutes: int) -> DailyPrices:
    """Complete days of a series as 96 quarter-hour values each (hourly values held over four quarter hours).

    A day is complete only if every slot of its regular grid has exactly one finite value and no timestamp
    falls between slots; a duplicated slot keeps its first value but marks the day incomplete.
    """
    if resolution_minutes not in (15, 60):
        raise ValueError(f"resolution_minutes must be 15 or 60, got {resolution_minutes}")
    ts = np.asarray(timestamps, dtype="datetime64[m]")
    vals = np.asarray(values, dtype=np.float64)
    if ts.shape != vals.shape or ts.ndim != 1:
        raise ValueError(
            f"timestamps and values must be 1-D of equal length, got {ts.shape} and {vals.shape}"
        )
    if ts.size == 0:
        return MappingProxyType({})
    slots = MINUTES_PER_DAY // resolution_minutes
    days = ts.astype("datetime64[D]")
    minute = (ts - days).astype(np.int64)
    unique_days, day_idx = np.unique(days, return_inverse=True)
    bad = np.zeros(unique_days.size, dtype=bool)
    bad[day_idx[(minute % resolution_minutes != 0) | ~np.isfinite(vals)]] = True
    key = day_idx * slots + minute // resolution_minutes
    unique_keys, first, counts = np.unique(key, return_index=True, return_counts=True)
    bad[unique_keys[counts > 1] // slots] = True
    grid = np.full((unique_days.size, slots), np.nan)
    grid.flat[unique_keys] = vals[first]
    complete = ~bad & np.all(np.isfinite(grid), axis=1)
    quarters = np.repeat(grid[complete], STEPS_PER_DAY // slots, axis=1)
    quarters.setflags(write=False)
    return MappingProxyType(dict(zip(unique_days[complete].astype(object), quarters, strict=True)))


def scenario_for_day(market: str, currency: str, daily: DailyPrices, day: date) -> Scenario:
    """The scenario of `day`, with lookahead and previous day from its neighbours in `daily`."""
    prices = daily[day]
    following = daily.get(day + timedelta(days=1))
    previous = daily.get(day - timedelta(days=1))
    return Scenario(
        market=market,
        day=day,
        currency=currency,
        prices=prices,
        lookahead_prices=prices[-LOOKAHEAD_STEPS:] if following is None else following[:LOOKAHEAD_STEPS],
        previous_day_prices=prices if previous is None else previous,
    )
