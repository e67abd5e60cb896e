"""Named scenario sets: their declarations, the registry `SCENARIO_SETS`, and building, resolving and summarising.

Every market has `<market>:train` and `<market>:test` (split by date, `SPLITS`) and the test-period subsets
`volatile` (SUBSET_DAYS largest daily spreads, max - min), `negative` (up to SUBSET_DAYS days with the most negative
quarter hours), `calm` (SUBSET_DAYS smallest spreads) and `monthly` (first complete day on or after the 15th of each
test month); the unprefixed names alias DEFAULT_MARKET's. Rankings break ties by date; a single-market set is in
date order. `default` holds, for each of DEFAULT_SET_MARKETS, one distinct test day of each day type (rule and
proxy in `benchmark.scenario_selection`), ordered by market, then date; `mixed:<day type>` holds each market's day
of that type and `epex3`, the earlier default, the volatile, negative and calm epex_da days. A day has the same
type in every set (`day_type_of`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import date
from functools import cache
from pathlib import Path

import numpy as np

from benchmark.scenario_selection import DAY_TYPES, pick_day_types, rank
from benchmark.scenarios.markets import DEFAULT_MARKET, MARKETS, get_market, load_market_scenarios
from benchmark.scenarios.price_file import load_price_file
from benchmark.scenarios.scenario import Scenario

SUBSET_DAYS = 10
# The markets of the cross-market sets (`default`, `mixed:<day type>`): one per bundled file; ERCOT by its
# real-time series, the only native quarter-hour one.
DEFAULT_SET_MARKETS = ("epex_da", "epex_id3", "belgium_da", "ercot_rtm")


@dataclass(frozen=True)
class Split:
    train_start: date
    train_end: date
    test_start: date
    test_end: date


# The lookahead of a split's last day reaches into the next split's first 12 h; it is only seen as a forecast,
# never scored.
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
    if Path(spec).exists():
        raise ValueError(f"{spec} is not a regular file (a pipe, a device or a directory): the suite reads a price "
                         "file more than once, so save the prices to a file and pass its path")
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
