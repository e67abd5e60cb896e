"""Price scenarios: one day of real market prices on a 15-minute grid, plus what a controller may forecast.

A `Scenario` is one calendar day (96 quarter hours) of actual prices, the next day's first 12 h
(`lookahead_prices`, for end-of-day horizons) and the previous day (for persistence forecasts).
Scenario sets are declarative (`ScenarioSet`) and built from the bundled series in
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
`test`, ...) are aliases for the default market `epex_da`. The set `default` holds three epex_da
test days: the most volatile, the one with the most negative quarter hours and the calmest; it is
the default profile because it covers the three price regimes and runs in minutes. Rankings break
ties by date; scenarios in a set are in date order.

Daylight saving: the files hold local clock time, so a DST day may repeat or skip an hour. A day is
complete only with exactly 24 hourly (or 96 quarter-hourly) distinct values on the regular grid;
incomplete days are dropped (in the bundled files: the Belgian DST days). A repeated hour keeps its
first value but still marks its day incomplete. Lookahead and previous day come from the real
series; where that neighbouring day is missing, the lookahead holds the day's own last 12 h and the
previous day falls back to the day itself. The lookahead of a split's last day reaches into the
next split's first 12 h; it is only seen as a forecast, never scored.

User files (`load_price_file`) must be strictly regular (no gaps, duplicates or DST jumps); every
complete day becomes a scenario. `resolve_scenarios` takes a set name or such a file path, so a
file works wherever a set name does.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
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

FloatArray = npt.NDArray[np.float64]

STEP_MINUTES = 15
STEP_HOURS = STEP_MINUTES / 60
STEPS_PER_DAY = 96
LOOKAHEAD_STEPS = 48
OBSERVATION_HOURS = 12
MINUTES_PER_DAY = 24 * 60
FORECAST_KINDS = ("perfect", "noisy", "persistence")
PRICE_DIR = Path(__file__).parent / "data" / "prices"
DEFAULT_MARKET = "epex_da"
# Plant nominal product and seed tank hold-up (benchmark.plant.parameters), literal to avoid a cycle.
DEFAULT_DEMAND_MOL_S = 18.24
DEFAULT_INITIAL_TANK_MOL = 1_728_000.0
# Random-walk-like day-ahead forecast error: 5/MWh after 1 h, 17/MWh after 12 h, 24/MWh after 24 h.
DEFAULT_NOISE_PER_SQRT_H = 5.0
SUBSET_DAYS = 10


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

    def __post_init__(self) -> None:
        if not isinstance(self.market, str) or not self.market:
            raise ValueError(f"market must be a non-empty string, got {self.market!r}")
        if not isinstance(self.currency, str) or not self.currency:
            raise ValueError(f"currency must be a non-empty string, got {self.currency!r}")
        if not isinstance(self.day, date) or isinstance(self.day, datetime):
            raise ValueError(f"day must be a datetime.date, got {self.day!r}")
        if self.forecast_kind not in FORECAST_KINDS:
            raise ValueError(f"forecast_kind must be one of {FORECAST_KINDS}, got {self.forecast_kind!r}")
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


Selector = Callable[[Sequence[Scenario], int | None], list[Scenario]]


def _by_volatility(candidates: Sequence[Scenario]) -> list[Scenario]:
    return sorted(candidates, key=lambda s: (-s.daily_spread, s.day))


def _by_negativity(candidates: Sequence[Scenario]) -> list[Scenario]:
    negative = [s for s in candidates if s.negative_quarter_hours > 0]
    return sorted(negative, key=lambda s: (-s.negative_quarter_hours, s.day))


def _by_calm(candidates: Sequence[Scenario]) -> list[Scenario]:
    return sorted(candidates, key=lambda s: (s.daily_spread, s.day))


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
    picked: list[Scenario] = []
    for ranked in (_by_volatility(candidates), _by_negativity(candidates), _by_calm(candidates)):
        pick = next((s for s in ranked if all(s.day != p.day for p in picked)), None)
        if pick is not None:
            picked.append(pick)
    return sorted(picked[:n], key=lambda s: s.day)


SELECTORS: dict[str, Selector] = {
    "all": lambda c, n: sorted(c, key=lambda s: s.day)[:n],
    "volatile": lambda c, n: _top(_by_volatility(c), n),
    "negative": lambda c, n: _top(_by_negativity(c), n),
    "calm": lambda c, n: _top(_by_calm(c), n),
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


def _registry() -> dict[str, ScenarioSet]:
    split = SPLITS[DEFAULT_MARKET]
    default = ScenarioSet(
        "default",
        DEFAULT_MARKET,
        f"{DEFAULT_MARKET} test days: most volatile, most negative quarter hours, calmest (covers the three "
        "price regimes and runs in minutes)",
        split.test_start,
        split.test_end,
        "regimes",
        3,
    )
    sets = [default, *_market_sets(DEFAULT_MARKET, "")]
    for market in MARKETS:
        sets.extend(_market_sets(market, f"{market}:"))
    return {s.name: s for s in sets}


SCENARIO_SETS: dict[str, ScenarioSet] = _registry()


def list_sets() -> list[str]:
    return list(SCENARIO_SETS)


def build_set(spec: ScenarioSet) -> list[Scenario]:
    """The scenarios a set declaration selects, in date order."""
    if spec.selector not in SELECTORS:
        raise ValueError(f"unknown selector {spec.selector!r}; valid selectors: {', '.join(SELECTORS)}")
    return SELECTORS[spec.selector](load_market_scenarios(spec.market, spec.start, spec.end), spec.n_days)


@cache
def _cached_set(name: str) -> tuple[Scenario, ...]:
    return tuple(build_set(SCENARIO_SETS[name]))


def _unknown_set(name: str) -> ValueError:
    return ValueError(
        f"unknown scenario set {name!r} (and no such file); valid set names: {', '.join(SCENARIO_SETS)}; "
        "or give the path of a CSV file with columns timestamp,price"
    )


def get_set(name: str) -> list[Scenario]:
    if name not in SCENARIO_SETS:
        raise _unknown_set(name)
    return list(_cached_set(name))


def resolve_scenarios(spec: str | Path) -> list[Scenario]:
    """A registered set name, or the path of a user price CSV (see `load_price_file`)."""
    if isinstance(spec, str) and spec in SCENARIO_SETS:
        return get_set(spec)
    if Path(spec).is_file():
        return load_price_file(spec)
    raise _unknown_set(str(spec))


def summarize(scenarios: Sequence[Scenario]) -> dict[str, object]:
    """Size, date range and quarter-hour price statistics of a list of scenarios."""
    if not scenarios:
        raise ValueError("cannot summarise an empty list of scenarios")
    prices = np.concatenate([s.prices for s in scenarios])
    return {
        "size": len(scenarios),
        "market": scenarios[0].market,
        "currency": scenarios[0].currency,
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
    return price


def _decode_error_line(exc: UnicodeDecodeError) -> int:
    """1-based line of the first undecodable byte."""
    return exc.object[: exc.start].count(b"\n") + 1


def _read_rows(path: Path) -> list[_Row]:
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
    rows = []
    for fields_ in reader:
        line = reader.line_num
        if not any(value.strip() for value in fields_):
            continue  # blank lines carry no data
        if len(fields_) != len(header):
            raise PriceFileError(path, line, f"expected {len(header)} fields, found {len(fields_)}")
        rows.append(
            _Row(
                line,
                _parse_timestamp(fields_[t_col].strip(), path, line),
                _parse_price(fields_[p_col].strip(), path, line),
            )
        )
    return rows


def _check_order(rows: Sequence[_Row], path: Path) -> None:
    seen: dict[datetime, int] = {}
    for i, row in enumerate(rows):
        if row.timestamp in seen:
            raise PriceFileError(
                path,
                row.line,
                f"duplicate timestamp {row.timestamp.isoformat()} (also on line "
                f"{seen[row.timestamp]}; a daylight-saving repeat must be removed)",
            )
        prev = rows[i - 1] if i else None
        if prev is not None and row.timestamp < prev.timestamp:
            raise PriceFileError(
                path,
                row.line,
                f"timestamp {row.timestamp.isoformat()} is earlier than "
                f"{prev.timestamp.isoformat()} on line {prev.line}; rows must be in time order",
            )
        seen[row.timestamp] = row.line


def _fmt_minutes(minutes: float) -> str:
    return f"{minutes / 60:g} h" if minutes >= 60 else f"{minutes:g} min"


def _resolution(rows: Sequence[_Row], path: Path) -> int:
    """Spacing in minutes (15 or 60): the most common step, each row checked against it."""
    steps = [(b.timestamp - a.timestamp).total_seconds() / 60 for a, b in pairwise(rows)]
    counts = Counter(steps)
    step = min(counts, key=lambda s: (-counts[s], s))
    if step not in (15, 60):
        first = next(i for i, s in enumerate(steps) if s not in (15, 60))
        raise PriceFileError(
            path,
            rows[first + 1].line,
            f"irregular spacing: {_fmt_minutes(steps[first])} after "
            f"line {rows[first].line}; expected 1 h or 15 min",
        )
    if rows[0].timestamp.minute % step or rows[0].timestamp.second or rows[0].timestamp.microsecond:
        raise PriceFileError(
            path,
            rows[0].line,
            f"timestamp {rows[0].timestamp.isoformat()} is not on the {_fmt_minutes(step)} grid",
        )
    for i, gap in enumerate(steps):
        if gap == step:
            continue
        prev, row = rows[i], rows[i + 1]
        if gap % step == 0:
            raise PriceFileError(
                path,
                row.line,
                f"gap in timestamps: {row.timestamp.isoformat()} follows "
                f"{prev.timestamp.isoformat()} (line {prev.line}), {int(gap // step) - 1} "
                f"value(s) missing at {_fmt_minutes(step)} spacing",
            )
        raise PriceFileError(
            path,
            row.line,
            f"irregular spacing: {_fmt_minutes(gap)} after line {prev.line}; expected {_fmt_minutes(step)}",
        )
    return int(step)


def load_price_file(
    path: str | Path, market_name: str | None = None, *, currency: str = "EUR"
) -> list[Scenario]:
    """Scenarios from a user CSV with columns `timestamp` (ISO 8601, local time) and `price` (currency/MWh).

    Hourly or quarter-hourly spacing is detected; every complete calendar day becomes a scenario
    (partial first and last days are dropped). Negative prices are valid. Malformed input raises
    PriceFileError.
    """
    path = Path(path)
    rows = _read_rows(path)
    short = "too short for one complete day (needs 24 hourly or 96 quarter-hourly values from 00:00)"
    if len(rows) < 2:
        raise PriceFileError(path, rows[-1].line if rows else 1, f"{short}; found {len(rows)} data row(s)")
    _check_order(rows, path)
    resolution = _resolution(rows, path)
    daily = daily_grid(
        np.array([r.timestamp for r in rows], dtype="datetime64[m]"),
        np.array([r.price for r in rows]),
        resolution,
    )
    if not daily:
        raise PriceFileError(
            path,
            rows[-1].line,
            f"{short}; data cover {rows[0].timestamp.isoformat()} to {rows[-1].timestamp.isoformat()}",
        )
    market = market_name or path.stem
    return [scenario_for_day(market, currency, daily, day) for day in sorted(daily)]
