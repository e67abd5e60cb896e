"""Price scenarios: one day of real market prices on a 15-minute grid, plus what a controller may forecast.

A `Scenario` is one calendar day (96 quarter hours) of actual prices, the next day's first 12 h
(`lookahead_prices`, for end-of-day horizons) and the previous day (for persistence forecasts).
Scenario sets are declarative (`ScenarioSet`; `MixedSet` across markets) and built from the bundled series in
`benchmark/data/prices/` (see the README there) with a fixed train/test split by date:

| market | train | test |
|---|---|---|
| epex_da, epex_id3 | 2023-01-01 .. 2023-12-31 | 2024-01-01 .. 2024-12-31 |
| belgium_da | 2022-07-01 .. 2023-06-30 | 2023-07-01 .. 2024-07-29 |
| ercot_dam, ercot_rtm | 2024-06-01 .. 2024-11-30 | 2024-12-01 .. 2025-03-27 |

Every market has `<market>:train`, `<market>:test` and the test-period subsets
`<market>:volatile` (10 largest daily spreads, max - min), `<market>:negative` (up to 10 days with
the most negative quarter hours), `<market>:calm` (10 smallest spreads) and `<market>:monthly`
(first complete day on or after the 15th of each test month). The unprefixed names (`train`,
`test`, ...) are aliases for the default market `epex_da`. Rankings break ties by date; scenarios
in a single-market set are in date order.

The default set `default` represents the problem across markets and day types: for each of
DEFAULT_SET_MARKETS (epex_da, epex_id3, belgium_da, ercot_rtm: one per bundled file) four distinct
test days, the most volatile, the one with the most negative quarter hours, the calmest and the one
of highest opportunity (`scenario_selection.shift_value`); a day leading two rankings goes to the
earlier type and the later one takes its next-ranked day (rule and proxy in `scenario_selection`).
It is ordered by market, then date. `day_type_of(scenario)` and `set_day_types(set_name)` give each
picked day's type, the same in every set; `mixed:<day type>` holds each market's day of that
type. `epex3` is the earlier three-day default: the volatile, negative and calm epex_da days.

Daylight saving: the files hold local clock time, so a DST day may repeat or skip an hour. A day is
complete only with exactly 24 hourly (or 96 quarter-hourly) distinct values on the regular grid;
incomplete days are dropped (in the bundled files: the Belgian DST days). A repeated hour keeps its
first value but still marks its day incomplete. Lookahead and previous day come from the real
series; where that neighbouring day is missing, the lookahead holds the day's own last 12 h and the
previous day falls back to the day itself. The lookahead of a split's last day reaches into the
next split's first 12 h; it is only seen as a forecast, never scored.

User files (`load_price_file`): hourly or quarter-hourly, in time order; every complete day becomes a
scenario. Whole days may be missing (e.g. two separate weeks in one file); partial days (at the ends or
next to missing days) and daylight-saving days (one night hour, starting 00:00 .. 03:00, missing or
repeated) are not used, and one PriceFileWarning lists the unused days with the reason
(`read_price_file` returns them instead). A gap or duplicate inside a day, a price beyond
+-PRICE_LIMIT_PER_MWH, NaN or infinity raise PriceFileError naming file and line. `resolve_scenarios`
takes a set name or such a file path, so a file works wherever a set name does.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import warnings
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from datetime import date, datetime, timedelta
from functools import cache
from itertools import pairwise
from pathlib import Path
from types import MappingProxyType

import numpy as np
import numpy.typing as npt
import pandas as pd

from benchmark.scenario_selection import DAY_TYPES, pick_day_types, rank

FloatArray = npt.NDArray[np.float64]

STEP_MINUTES = 15
STEP_HOURS = STEP_MINUTES / 60
STEPS_PER_DAY = 96
LOOKAHEAD_STEPS = 48
OBSERVATION_HOURS = 12
MINUTES_PER_DAY = 24 * 60
FORECAST_KINDS = ("perfect", "noisy", "persistence")
# Where every episode starts and what the reference holds: the cost-optimal steady state at demand (default), or
# the seed paper's nominal point (40 mol/s, xi_tur 0.05, xi_top 0.52, sump at M_S0).
OPERATING_POINTS = ("economic", "nominal")
PRICE_DIR = Path(__file__).parent / "data" / "prices"
UNKNOWN_CURRENCY = "currency"  # the label of a user's prices whose file names no currency
DEFAULT_MARKET = "epex_da"
# Plant nominal product and seed tank hold-up (benchmark.plant.parameters), literal to avoid a cycle.
DEFAULT_DEMAND_MOL_S = 18.24
DEFAULT_INITIAL_TANK_MOL = 1_728_000.0
# Random-walk-like day-ahead forecast error: 5/MWh after 1 h, 17/MWh after 12 h, 24/MWh after 24 h.
DEFAULT_NOISE_PER_SQRT_H = 5.0
SUBSET_DAYS = 10
# User files: beyond any market's price limits (SIDC intraday +-9 999 EUR/MWh, ERCOT's cap 5 000 USD/MWh), so a
# value outside is a unit or decimal-separator slip rather than a price.
PRICE_LIMIT_PER_MWH = 10_000.0
# Clocks change at night: a missing or repeated hour starting at 00:00 .. 03:00 marks a daylight-saving day.
DST_HOURS = range(4)
# The markets of the cross-market sets (`default`, `mixed:<day type>`): one per bundled file; ERCOT by its
# real-time series, the only native quarter-hour one.
DEFAULT_SET_MARKETS = ("epex_da", "epex_id3", "belgium_da", "ercot_rtm")


# --------------------------------------------------------------------------------------------- markets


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


# --------------------------------------------------------------------------------------------- scenario


def _frozen_array(values: object, name: str, length: int) -> FloatArray:
    # A private copy (freezing must not leak to the caller); + 0.0 turns -0.0 into 0.0 for hashing.
    arr = np.array(values, dtype=np.float64) + 0.0
    if arr.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(arr)))} NaN/inf value(s)")
    arr.setflags(write=False)
    return arr


def _finite_float(value: object, name: str, minimum: float) -> float:
    out = float(value)  # type: ignore[arg-type]
    if not math.isfinite(out) or out < minimum:
        raise ValueError(f"{name} must be a finite number >= {minimum}, got {value!r}")
    return out


@dataclass(frozen=True, eq=False)
class Scenario:
    """One day of prices in `currency`/MWh on the 15-minute grid.

    Equality and hashing go through `content_hash` (numpy arrays have no usable `==` for dataclasses).
    `noise_eur_per_mwh_per_sqrt_h` is in the scenario's currency despite its name: the noisy forecast error at
    lead time L hours has standard deviation noise * sqrt(L).
    """

    market: str
    day: date
    currency: str
    prices: FloatArray = field(repr=False)
    lookahead_prices: FloatArray = field(repr=False)
    previous_day_prices: FloatArray = field(repr=False)
    forecast_kind: str = "perfect"
    forecast_seed: int = 0
    demand_mol_s: float = DEFAULT_DEMAND_MOL_S
    initial_tank_mol: float = DEFAULT_INITIAL_TANK_MOL
    noise_eur_per_mwh_per_sqrt_h: float = DEFAULT_NOISE_PER_SQRT_H
    operating_point: str = "economic"

    def __post_init__(self) -> None:
        if not isinstance(self.market, str) or not self.market:
            raise ValueError(f"market must be a non-empty string, got {self.market!r}")
        if not isinstance(self.currency, str) or not self.currency:
            raise ValueError(f"currency must be a non-empty string, got {self.currency!r}")
        if not isinstance(self.day, date) or isinstance(self.day, datetime):
            raise ValueError(f"day must be a datetime.date, got {self.day!r}")
        if self.forecast_kind not in FORECAST_KINDS:
            raise ValueError(f"forecast_kind must be one of {FORECAST_KINDS}, got {self.forecast_kind!r}")
        if self.operating_point not in OPERATING_POINTS:
            raise ValueError(f"operating_point must be one of {OPERATING_POINTS}, got {self.operating_point!r}")
        if not isinstance(self.forecast_seed, int | np.integer) or isinstance(self.forecast_seed, bool):
            raise ValueError(f"forecast_seed must be an int, got {self.forecast_seed!r}")
        if self.forecast_seed < 0:  # numpy seed sequences reject negative entropy
            raise ValueError(f"forecast_seed must be >= 0, got {self.forecast_seed}")
        set_ = object.__setattr__  # frozen: normalise once at construction
        set_(self, "forecast_seed", int(self.forecast_seed))
        set_(self, "prices", _frozen_array(self.prices, "prices", STEPS_PER_DAY))
        set_(
            self,
            "lookahead_prices",
            _frozen_array(self.lookahead_prices, "lookahead_prices", LOOKAHEAD_STEPS),
        )
        set_(
            self,
            "previous_day_prices",
            _frozen_array(self.previous_day_prices, "previous_day_prices", STEPS_PER_DAY),
        )
        set_(self, "demand_mol_s", _finite_float(self.demand_mol_s, "demand_mol_s", 0.0))
        set_(self, "initial_tank_mol", _finite_float(self.initial_tank_mol, "initial_tank_mol", 0.0))
        set_(
            self,
            "noise_eur_per_mwh_per_sqrt_h",
            _finite_float(self.noise_eur_per_mwh_per_sqrt_h, "noise_eur_per_mwh_per_sqrt_h", 0.0),
        )

    @property
    def name(self) -> str:
        return f"{self.market}/{self.day.isoformat()}"

    @property
    def content_hash(self) -> str:
        """sha256 (first 16 hex chars) over every field, arrays by their little-endian float64 bytes."""
        digest = hashlib.sha256()
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                payload = value.astype("<f8").tobytes()
            elif isinstance(value, date):
                payload = value.isoformat().encode()
            else:
                payload = repr(value).encode()
            # Length prefixes keep field boundaries unambiguous.
            digest.update(f"{f.name}:{len(payload)}:".encode())
            digest.update(payload)
        return digest.hexdigest()[:16]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.content_hash == other.content_hash

    def __hash__(self) -> int:
        return int(self.content_hash, 16)

    @property
    def actual_prices(self) -> FloatArray:
        """The 144 actual prices from the start of the day to the end of the lookahead."""
        return np.concatenate([self.prices, self.lookahead_prices])

    @property
    def daily_spread(self) -> float:
        return float(self.prices.max() - self.prices.min())

    @property
    def negative_quarter_hours(self) -> int:
        return int(np.count_nonzero(self.prices < 0))

    def forecast(self, step: int, horizon: int) -> FloatArray:
        """Prices visible at decision `step` (0..95) for quarter hours step .. step + horizon - 1."""
        available = STEPS_PER_DAY + LOOKAHEAD_STEPS - step
        if not 0 <= step < STEPS_PER_DAY:
            raise ValueError(f"step must be in 0..{STEPS_PER_DAY - 1}, got {step}")
        if not 1 <= horizon <= available:
            raise ValueError(f"horizon must be in 1..{available} at step {step}, got {horizon}")
        targets = slice(step, step + horizon)
        if self.forecast_kind == "persistence":
            # Target t's price 24 h earlier is index t of [previous day, today].
            return np.concatenate([self.previous_day_prices, self.prices])[targets]
        actual = self.actual_prices[targets]
        if self.forecast_kind == "perfect":
            return actual
        rng = np.random.default_rng([self.forecast_seed, step, self.day.toordinal()])
        # Draw for all available targets so a shorter horizon is a prefix of a longer one.
        shocks = rng.standard_normal(available)[:horizon]
        lead_h = np.arange(horizon) * STEP_HOURS
        return actual + shocks * self.noise_eur_per_mwh_per_sqrt_h * np.sqrt(lead_h)

    def observation_prices(self, step: int) -> FloatArray:
        """Hourly means of `forecast(step, 48)`: the 12-value price part of the RL observation."""
        per_hour = 60 // STEP_MINUTES
        return (
            self.forecast(step, OBSERVATION_HOURS * per_hour)
            .reshape(OBSERVATION_HOURS, per_hour)
            .mean(axis=1)
        )

    def with_forecast(self, kind: str, seed: int = 0) -> Scenario:
        return replace(self, forecast_kind=kind, forecast_seed=seed)


# --------------------------------------------------------------------------------------------- series -> days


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


@cache
def market_days(market: str) -> DailyPrices:
    """Complete days of a bundled market series (parsed once per process)."""
    spec = get_market(market)
    frame = pd.read_csv(PRICE_DIR / spec.file, usecols=["timestamp", spec.column])
    stamps = pd.to_datetime(frame["timestamp"], format="%Y-%m-%dT%H:%M").to_numpy(dtype="datetime64[m]")
    return daily_grid(stamps, frame[spec.column].to_numpy(dtype=np.float64), spec.resolution_minutes)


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


def load_market_scenarios(market: str, start: date | None = None, end: date | None = None) -> list[Scenario]:
    """Every complete day of a bundled market in [start, end] (inclusive), in date order."""
    daily = market_days(market)
    currency = MARKETS[market].currency
    return [
        scenario_for_day(market, currency, daily, day)
        for day in sorted(daily)
        if (start is None or day >= start) and (end is None or day <= end)
    ]


# --------------------------------------------------------------------------------------------- sets


@dataclass(frozen=True)
class Split:
    train_start: date
    train_end: date
    test_start: date
    test_end: date


SPLITS: dict[str, Split] = {
    "epex_da": Split(date(2023, 1, 1), date(2023, 12, 31), date(2024, 1, 1), date(2024, 12, 31)),
    "epex_id3": Split(date(2023, 1, 1), date(2023, 12, 31), date(2024, 1, 1), date(2024, 12, 31)),
    "belgium_da": Split(date(2022, 7, 1), date(2023, 6, 30), date(2023, 7, 1), date(2024, 7, 29)),
    "ercot_dam": Split(date(2024, 6, 1), date(2024, 11, 30), date(2024, 12, 1), date(2025, 3, 27)),
    "ercot_rtm": Split(date(2024, 6, 1), date(2024, 11, 30), date(2024, 12, 1), date(2025, 3, 27)),
}


@dataclass(frozen=True)
class ScenarioSet:
    """Declarative set: the days of `market` in [start, end] chosen by `selector` (at most `n_days`)."""

    name: str
    market: str
    description: str
    start: date
    end: date
    selector: str = "all"
    n_days: int | None = None


@dataclass(frozen=True)
class MixedSet:
    """Declarative cross-market set: the test days of each of `markets` whose day type is in `day_types`.

    The day types come from `market_day_types`, always over all of DAY_TYPES, so a day has the same type in
    every set (collisions between types are resolved once, per market).
    """

    name: str
    description: str
    markets: tuple[str, ...]
    day_types: tuple[str, ...] = DAY_TYPES

    def __post_init__(self) -> None:
        for market in self.markets:
            get_market(market)
        unknown = [t for t in self.day_types if t not in DAY_TYPES]
        if unknown:
            raise ValueError(f"unknown day type {unknown[0]!r}; valid day types: {', '.join(DAY_TYPES)}")


Selector = Callable[[Sequence[Scenario], int | None], list[Scenario]]


def _top(ranked: list[Scenario], n: int | None) -> list[Scenario]:
    return sorted(ranked[:n], key=lambda s: s.day)


def _select_monthly(candidates: Sequence[Scenario], n: int | None) -> list[Scenario]:
    firsts: dict[tuple[int, int], Scenario] = {}
    for s in sorted(candidates, key=lambda s: s.day):
        if s.day.day >= 15:
            firsts.setdefault((s.day.year, s.day.month), s)
    return list(firsts.values())[:n]


def _select_regimes(candidates: Sequence[Scenario], n: int | None) -> list[Scenario]:
    # One day per regime; a day leading two rankings is not reused, the next-ranked day fills in.
    picked = [s for _, s in pick_day_types(candidates, ("volatile", "negative", "calm"))]
    return sorted(picked[:n], key=lambda s: s.day)


SELECTORS: dict[str, Selector] = {
    "all": lambda c, n: sorted(c, key=lambda s: s.day)[:n],
    "volatile": lambda c, n: _top(rank(c, "volatile"), n),
    "negative": lambda c, n: _top(rank(c, "negative"), n),
    "calm": lambda c, n: _top(rank(c, "calm"), n),
    "monthly": _select_monthly,
    "regimes": _select_regimes,
}


def _market_sets(market: str, prefix: str) -> list[ScenarioSet]:
    split = SPLITS[market]
    test = (split.test_start, split.test_end)
    n = SUBSET_DAYS
    return [
        ScenarioSet(f"{prefix}train", market, f"{market} training days", split.train_start, split.train_end),
        ScenarioSet(f"{prefix}test", market, f"{market} test days", *test),
        ScenarioSet(
            f"{prefix}volatile",
            market,
            f"{market}: {n} test days with the largest daily spread",
            *test,
            "volatile",
            n,
        ),
        ScenarioSet(
            f"{prefix}negative",
            market,
            f"{market}: up to {n} test days with the most negative quarter hours",
            *test,
            "negative",
            n,
        ),
        ScenarioSet(
            f"{prefix}calm",
            market,
            f"{market}: {n} test days with the smallest daily spread",
            *test,
            "calm",
            n,
        ),
        ScenarioSet(
            f"{prefix}monthly",
            market,
            f"{market}: first complete day on or after the 15th of each test month",
            *test,
            "monthly",
        ),
    ]


_TYPE_WORDS = {
    "volatile": "most volatile",
    "negative": "most negative-price",
    "calm": "calmest",
    "opportunity": "highest-opportunity",
}


def _mixed_sets() -> list[MixedSet]:
    markets = DEFAULT_SET_MARKETS
    default = MixedSet(
        "default",
        f"{len(DAY_TYPES)} test days per market ({', '.join(markets)}): "
        + ", ".join(_TYPE_WORDS[t] for t in DAY_TYPES),
        markets,
    )
    per_type = [
        MixedSet(f"mixed:{t}", f"the {_TYPE_WORDS[t]} test day of each of {', '.join(markets)}", markets, (t,))
        for t in DAY_TYPES
    ]
    return [default, *per_type]


def _registry() -> dict[str, ScenarioSet | MixedSet]:
    split = SPLITS[DEFAULT_MARKET]
    epex3 = ScenarioSet(
        "epex3",
        DEFAULT_MARKET,
        f"{DEFAULT_MARKET} test days: most volatile, most negative quarter hours, calmest (the former "
        "default; runs in minutes)",
        split.test_start,
        split.test_end,
        "regimes",
        3,
    )
    sets: list[ScenarioSet | MixedSet] = [*_mixed_sets(), epex3, *_market_sets(DEFAULT_MARKET, "")]
    for market in MARKETS:
        sets.extend(_market_sets(market, f"{market}:"))
    return {s.name: s for s in sets}


SCENARIO_SETS: dict[str, ScenarioSet | MixedSet] = _registry()


def list_sets() -> list[str]:
    return list(SCENARIO_SETS)


@cache
def market_day_types(market: str) -> tuple[tuple[str, Scenario], ...]:
    """(day type, scenario) of `market`'s test days picked by `pick_day_types` over DAY_TYPES, in date order."""
    split = SPLITS[market]
    picks = pick_day_types(load_market_scenarios(market, split.test_start, split.test_end), DAY_TYPES)
    return tuple(sorted(picks, key=lambda pick: pick[1].day))


def day_type_of(scenario: Scenario | str) -> str | None:
    """The day type a scenario (or scenario name `market/YYYY-MM-DD`) has by the day-type rule, None if it has none.

    Only test days of bundled markets can have one; every set containing the day agrees on it. A Scenario must
    also carry the bundled prices (a user file named like a market gets no type).
    """
    market, _, day = (scenario if isinstance(scenario, str) else scenario.name).partition("/")
    if market not in SPLITS:
        return None
    for day_type, pick in market_day_types(market):
        if pick.day.isoformat() == day:
            same = isinstance(scenario, str) or np.array_equal(scenario.prices, pick.prices)
            return day_type if same else None
    return None


def set_day_types(name: str) -> dict[str, str]:
    """Scenario name -> day type for the scenarios of set `name` that have one (see `day_type_of`)."""
    return {s.name: t for s in get_set(name) if (t := day_type_of(s)) is not None}


def build_set(spec: ScenarioSet | MixedSet) -> list[Scenario]:
    """The scenarios a set declaration selects: in date order, a MixedSet by market (in its order), then date."""
    if isinstance(spec, MixedSet):
        return [s for m in spec.markets for t, s in market_day_types(m) if t in spec.day_types]
    if spec.selector not in SELECTORS:
        raise ValueError(f"unknown selector {spec.selector!r}; valid selectors: {', '.join(SELECTORS)}")
    return SELECTORS[spec.selector](load_market_scenarios(spec.market, spec.start, spec.end), spec.n_days)


@cache
def _cached_set(name: str) -> tuple[Scenario, ...]:
    return tuple(build_set(SCENARIO_SETS[name]))


def _unknown_set(name: str) -> ValueError:
    return ValueError(
        f"unknown scenario set {name!r} (and no such file); valid set names: {', '.join(SCENARIO_SETS)}; "
        "or one bundled day as market/YYYY-MM-DD, or the path of a CSV file with columns timestamp,price"
    )


def get_set(name: str) -> list[Scenario]:
    if name not in SCENARIO_SETS:
        raise _unknown_set(name)
    return list(_cached_set(name))


def single_day(name: str) -> list[Scenario] | None:
    """The bundled day named ``market/YYYY-MM-DD`` (a scenario's name), or None if ``name`` is not of that form."""
    market, _, day_text = name.partition("/")
    if market not in MARKETS or not day_text:
        return None
    try:
        day = date.fromisoformat(day_text)
    except ValueError:
        return None
    found = load_market_scenarios(market, day, day)
    if not found:
        raise ValueError(f"{market} has no complete day {day_text} in its bundled prices")
    return found


def resolve_scenarios(spec: str | Path) -> list[Scenario]:
    """A registered set name, one bundled day by its scenario name (``epex_da/2023-07-15``), or the path of a
    user price CSV (see `load_price_file`)."""
    if isinstance(spec, str) and spec in SCENARIO_SETS:
        return get_set(spec)
    day = single_day(spec) if isinstance(spec, str) else None
    if day is not None:
        return day
    if Path(spec).is_file():
        return load_price_file(spec)
    raise _unknown_set(str(spec))


def summarize(scenarios: Sequence[Scenario]) -> dict[str, object]:
    """Size, date range and quarter-hour price statistics of a list of scenarios."""
    if not scenarios:
        raise ValueError("cannot summarise an empty list of scenarios")
    prices = np.concatenate([s.prices for s in scenarios])
    # Cross-market sets name every market and currency (in order of appearance); their price statistics mix them.
    return {
        "size": len(scenarios),
        "market": ",".join(dict.fromkeys(s.market for s in scenarios)),
        "currency": ",".join(dict.fromkeys(s.currency for s in scenarios)),
        "first_day": min(s.day for s in scenarios).isoformat(),
        "last_day": max(s.day for s in scenarios).isoformat(),
        "mean": float(prices.mean()),
        "std": float(prices.std()),
        "min": float(prices.min()),
        "max": float(prices.max()),
        "mean_daily_spread": float(np.mean([s.daily_spread for s in scenarios])),
        "negative_share": float(np.mean(prices < 0)),
    }


def set_summary(name: str) -> dict[str, object]:
    """`summarize` of a set (or user file) plus its name and description, for listings."""
    spec = SCENARIO_SETS.get(name)
    description = spec.description if spec is not None else f"prices from file {name}"
    return {"name": name, "description": description, **summarize(resolve_scenarios(name))}


# --------------------------------------------------------------------------------------------- user files


class PriceFileError(ValueError):
    """Malformed user price file; the message names the file, the line (header = 1) and the problem."""

    def __init__(self, path: str | Path, line: int, problem: str) -> None:
        super().__init__(f"{path}, line {line}: {problem}")
        self.path = str(path)
        self.line = line
        self.problem = problem


@dataclass(frozen=True)
class _Row:
    line: int
    timestamp: datetime
    price: float


def _parse_timestamp(text: str, path: Path, line: int) -> datetime:
    try:
        stamp = datetime.fromisoformat(text)
    except ValueError:
        raise PriceFileError(
            path, line, f"cannot parse timestamp {text!r} (expected e.g. 2024-03-05T14:00)"
        ) from None
    if stamp.tzinfo is not None:
        raise PriceFileError(
            path, line, f"timestamp {text!r} has a UTC offset; give local clock time without one"
        )
    return stamp


def _parse_price(text: str, path: Path, line: int) -> float:
    try:
        price = float(text)
    except ValueError:
        raise PriceFileError(path, line, f"price {text!r} is not a number") from None
    if not math.isfinite(price):
        raise PriceFileError(path, line, f"price {text!r} is not finite (NaN or infinity)")
    if abs(price) > PRICE_LIMIT_PER_MWH:
        raise PriceFileError(
            path,
            line,
            f"price {text} is outside the plausible range -{PRICE_LIMIT_PER_MWH:g} .. {PRICE_LIMIT_PER_MWH:g} "
            "per MWh (a unit or decimal-separator slip?)",
        )
    return price


def _decode_error_line(exc: UnicodeDecodeError) -> int:
    """1-based line of the first undecodable byte."""
    return exc.object[: exc.start].count(b"\n") + 1


def _read_rows(path: Path) -> tuple[list[_Row], str | None]:
    """The rows, and the file's currency if it has a ``currency`` column (one value throughout)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise PriceFileError(path, _decode_error_line(exc), "file is not UTF-8 text") from None
    if not text.strip():
        raise PriceFileError(path, 1, "file is empty")
    reader = csv.reader(io.StringIO(text, newline=""))
    header = [name.strip() for name in next(reader)]
    for column in ("timestamp", "price"):
        if column not in header:
            raise PriceFileError(path, 1, f"missing column {column!r} (header has {', '.join(header)})")
    t_col, p_col = header.index("timestamp"), header.index("price")
    c_col = header.index("currency") if "currency" in header else None
    currency: str | None = None
    rows = []
    for fields_ in reader:
        line = reader.line_num
        if not any(value.strip() for value in fields_):
            continue  # blank lines carry no data
        if len(fields_) != len(header):
            raise PriceFileError(path, line, f"expected {len(header)} fields, found {len(fields_)}")
        if c_col is not None:
            value = fields_[c_col].strip()
            if not value or (currency is not None and value != currency):
                raise PriceFileError(path, line, f"currency {value!r} differs from the file's {currency!r}: one "
                                     "currency per file")
            currency = value
        rows.append(
            _Row(
                line,
                _parse_timestamp(fields_[t_col].strip(), path, line),
                _parse_price(fields_[p_col].strip(), path, line),
            )
        )
    return rows, currency


def _dst_repeat(rows: Sequence[_Row], i: int, step: int) -> int:
    """Rows from `i` on that repeat the clock hour just before them (a 25-hour day), else 0.

    rows[i] must go back to hh:00 with hh in DST_HOURS, and both copies of the hour must be complete.
    """
    k = 60 // step
    if i < k:
        return 0
    start = rows[i].timestamp
    hour = [start + timedelta(minutes=step * j) for j in range(k)]
    night = start.hour in DST_HOURS and start.minute == start.second == start.microsecond == 0
    same = [r.timestamp for r in rows[i - k : i]] == hour == [r.timestamp for r in rows[i : i + k]]
    return k if night and same else 0


def _check_order(rows: Sequence[_Row], step: int, path: Path) -> None:
    """Timestamps strictly increase, except for one repeated night hour on a daylight-saving day."""
    seen: dict[datetime, int] = {rows[0].timestamp: rows[0].line}
    i = 1
    while i < len(rows):
        prev, row = rows[i - 1], rows[i]
        if row.timestamp > prev.timestamp:
            seen[row.timestamp] = row.line
            i += 1
            continue
        repeated = _dst_repeat(rows, i, step)
        if repeated:
            i += repeated
            continue
        if row.timestamp in seen:
            raise PriceFileError(
                path,
                row.line,
                f"duplicate timestamp {row.timestamp.isoformat()} (also on line {seen[row.timestamp]}; only a "
                f"whole night hour of a daylight-saving day may repeat)",
            )
        raise PriceFileError(
            path,
            row.line,
            f"timestamp {row.timestamp.isoformat()} is earlier than "
            f"{prev.timestamp.isoformat()} on line {prev.line}; rows must be in time order",
        )


def _fmt_minutes(minutes: float) -> str:
    return f"{minutes / 60:g} h" if minutes >= 60 else f"{minutes:g} min"


def _grid_step(rows: Sequence[_Row], path: Path) -> int:
    """Spacing in minutes (15 or 60): the most common forward step (gaps between days do not outvote it)."""
    steps = [(b.timestamp - a.timestamp).total_seconds() / 60 for a, b in pairwise(rows)]
    counts = Counter(s for s in steps if s > 0)
    if not counts:
        raise PriceFileError(path, rows[1].line, "timestamps never advance; rows must be in time order")
    step = min(counts, key=lambda s: (-counts[s], s))
    if step not in (15, 60):
        first = next(i for i, s in enumerate(steps) if s not in (15, 60))
        raise PriceFileError(
            path,
            rows[first + 1].line,
            f"irregular spacing: {_fmt_minutes(steps[first])} after "
            f"line {rows[first].line}; expected 1 h or 15 min",
        )
    return int(step)


def _split_days(rows: Sequence[_Row]) -> list[list[_Row]]:
    """Runs of rows of one calendar date (rows are in time order, so each date is one run)."""
    days: list[list[_Row]] = []
    for row in rows:
        if days and days[-1][0].timestamp.date() == row.timestamp.date():
            days[-1].append(row)
        else:
            days.append([row])
    return days


def _minute_of_day(stamp: datetime) -> float:
    return stamp.hour * 60 + stamp.minute + (stamp.second + stamp.microsecond / 1e6) / 60


def _day_prices(rows: Sequence[_Row], step: int, path: Path) -> tuple[FloatArray | None, str]:
    """The day's 96 quarter-hour prices, or None and why the day is not used; a gap inside the day raises.

    Expects rows that passed `_check_order`: a step back is a daylight-saving repeat.
    """
    if _minute_of_day(rows[0].timestamp) % step:
        raise PriceFileError(
            path, rows[0].line, f"timestamp {rows[0].timestamp.isoformat()} is not on the {_fmt_minutes(step)} grid"
        )
    values = [rows[0].price]
    notes: list[str] = []
    i = 1
    while i < len(rows):
        prev, row = rows[i - 1], rows[i]
        gap = (row.timestamp - prev.timestamp).total_seconds() / 60
        skipped_from = prev.timestamp + timedelta(minutes=step)
        if gap == step:
            values.append(row.price)
        elif gap <= 0:
            notes.append(f"daylight saving, 25 h: the {row.timestamp:%H}:00 hour twice")
            i += 60 // step - 1  # past the repeated hour
        elif gap % step:
            raise PriceFileError(
                path,
                row.line,
                f"irregular spacing: {_fmt_minutes(gap)} after line {prev.line}; expected {_fmt_minutes(step)}",
            )
        elif gap == 60 + step and skipped_from.minute == 0 and skipped_from.hour in DST_HOURS:
            notes.append(f"daylight saving, 23 h: no {skipped_from:%H}:00 hour")
        else:
            raise PriceFileError(
                path,
                row.line,
                f"gap in timestamps: {row.timestamp.isoformat()} follows "
                f"{prev.timestamp.isoformat()} (line {prev.line}), {int(gap // step) - 1} "
                f"value(s) missing at {_fmt_minutes(step)} spacing; only whole days may be missing",
            )
        i += 1
    if _minute_of_day(rows[0].timestamp) > 0:
        notes.append(f"partial, first value at {rows[0].timestamp:%H:%M}")
    if _minute_of_day(rows[-1].timestamp) < MINUTES_PER_DAY - step:
        notes.append(f"partial, last value at {rows[-1].timestamp:%H:%M}")
    if notes:
        return None, ", ".join(notes)
    return np.repeat(np.array(values), step // STEP_MINUTES), ""


class PriceFileWarning(UserWarning):
    """A user price file loaded, but some days between its first and last give no scenario."""


@dataclass(frozen=True)
class SkippedDays:
    """Days `first` .. `last` (inclusive) of a user price file that give no scenario, and why."""

    first: date
    last: date
    reason: str

    def __str__(self) -> str:
        span = self.first.isoformat() if self.first == self.last else f"{self.first} .. {self.last}"
        return f"{span} ({self.reason})"


@dataclass(frozen=True)
class PriceFile:
    """A parsed user price file: a scenario per complete day and, in date order, the days that give none."""

    path: Path
    scenarios: tuple[Scenario, ...]
    skipped: tuple[SkippedDays, ...]

    @property
    def note(self) -> str:
        """One line for the user: how many days are used and which are not, with the reason."""
        unused = "; ".join(str(s) for s in self.skipped) or "none"
        return f"{self.path}: {len(self.scenarios)} complete day(s) used; not used: {unused}"


def read_price_file(path: str | Path, market_name: str | None = None, *, currency: str | None = None) -> PriceFile:
    """`load_price_file` returning the skipped days instead of warning about them."""
    path = Path(path)
    rows, file_currency = _read_rows(path)
    currency = file_currency or currency or UNKNOWN_CURRENCY
    short = "too short for one complete day (needs 24 hourly or 96 quarter-hourly values from 00:00)"
    if len(rows) < 2:
        raise PriceFileError(path, rows[-1].line if rows else 1, f"{short}; found {len(rows)} data row(s)")
    step = _grid_step(rows, path)
    _check_order(rows, step, path)
    daily: dict[date, FloatArray] = {}
    skipped: list[SkippedDays] = []
    previous: date | None = None
    for day_rows in _split_days(rows):
        day = day_rows[0].timestamp.date()
        if previous is not None and day - previous > timedelta(days=1):
            skipped.append(SkippedDays(previous + timedelta(days=1), day - timedelta(days=1), "no data"))
        previous = day
        prices, reason = _day_prices(day_rows, step, path)
        if prices is not None and not np.any(prices):
            # Nothing costs anything: every controller saves 0 of 0, and percentages of it are undefined.
            prices, reason = None, "every price is 0"
        if prices is None:
            skipped.append(SkippedDays(day, day, reason))
        else:
            daily[day] = prices
    if not daily:
        unused = f"; not used: {'; '.join(str(s) for s in skipped)}" if skipped else ""
        raise PriceFileError(
            path,
            rows[-1].line,
            f"{short}; data cover {rows[0].timestamp.isoformat()} to {rows[-1].timestamp.isoformat()}{unused}",
        )
    market = market_name or path.stem
    scenarios = tuple(scenario_for_day(market, currency, daily, day) for day in sorted(daily))
    return PriceFile(path, scenarios, tuple(skipped))


def load_price_file(
    path: str | Path, market_name: str | None = None, *, currency: str | None = None
) -> list[Scenario]:
    """Scenarios from a user CSV with columns `timestamp` (ISO 8601, local time) and `price` (currency/MWh), and
    optionally `currency` (e.g. EUR; else ``currency``, else "currency": a user's file does not say).

    Hourly or quarter-hourly spacing is detected; every complete calendar day becomes a scenario. Whole days may
    be missing; partial days (at the ends or next to missing days) and daylight-saving days (one night hour
    missing or repeated) are not used, and a PriceFileWarning (printed once per process to stderr) lists them
    with the reason. Negative prices are valid; prices beyond +-PRICE_LIMIT_PER_MWH, NaN, a gap inside a day and
    any other malformed input raise PriceFileError naming the line.
    """
    loaded = read_price_file(path, market_name, currency=currency)
    if loaded.skipped:
        warnings.warn(loaded.note, PriceFileWarning, stacklevel=2)
    return list(loaded.scenarios)
