"""Day types and the reproducible rule that picks one test day of each type per market.

The four day types, each a ranking of a market's test days (ties broken by the earlier date):

| day type | ranking |
|---|---|
| `volatile` | largest daily spread (max - min) first |
| `negative` | most quarter hours with a negative price first (days without any are not ranked) |
| `calm` | smallest daily spread first |
| `opportunity` | largest `shift_value` first |

`pick_day_types` takes the types in that order and gives each the best-ranked day not yet taken by an earlier
type (the most volatile day is often also the one of highest opportunity; the later type then gets its
next-ranked day). A market with no negative-price day left gets its next opportunity day in the `negative` slot,
labelled `opportunity`. The functions are pure: they only read `day`, `prices`, `daily_spread` and
`negative_quarter_hours` of the candidates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import date
from typing import Protocol, TypeVar

import numpy as np
import numpy.typing as npt

# Measured on the plant's economic steady state: cutting production below demand saves this much energy per mol
# of product not made, and producing above demand (into the tank, liquefaction included) costs this much per mol.
SAVING_KJ_PER_MOL = 17.7
SURPLUS_COST_KJ_PER_MOL = 37.4

DAY_TYPES = ("volatile", "negative", "calm", "opportunity")
# The type whose ranking fills a slot when its own ranking has no day left.
FALLBACK_TYPES = {"negative": "opportunity"}


class PriceDay(Protocol):
    """What the rankings read of a day (a `benchmark.scenarios.Scenario` is one)."""

    @property
    def day(self) -> date: ...

    @property
    def prices(self) -> npt.NDArray[np.float64]: ...

    @property
    def daily_spread(self) -> float: ...

    @property
    def negative_quarter_hours(self) -> int: ...


D = TypeVar("D", bound=PriceDay)


def shift_value(prices: npt.ArrayLike) -> float:
    """Price-only proxy of what storage-based load shifting can earn in a day (kJ * price per mol; ranking only).

    The i-th highest quarter-hour price is paired with the i-th lowest (disjoint pairs, top half against bottom
    half); moving one mol of production from the high to the low quarter hour earns
    SAVING_KJ_PER_MOL * high - SURPLUS_COST_KJ_PER_MOL * low, so with positive prices a pair pays only when
    high > 2.11 * low. Unprofitable pairs count zero. Tank size, ramp limits and dynamics are ignored.
    """
    ordered = np.sort(np.asarray(prices, dtype=np.float64))
    half = ordered.size // 2
    low, high = ordered[:half], ordered[::-1][:half]
    return float(np.maximum(0.0, SAVING_KJ_PER_MOL * high - SURPLUS_COST_KJ_PER_MOL * low).sum())


_SORT_KEYS: dict[str, Callable[[PriceDay], tuple[float, date]]] = {
    "volatile": lambda d: (-d.daily_spread, d.day),
    "negative": lambda d: (-d.negative_quarter_hours, d.day),
    "calm": lambda d: (d.daily_spread, d.day),
    "opportunity": lambda d: (-shift_value(d.prices), d.day),
}


def rank(candidates: Sequence[D], day_type: str) -> list[D]:
    """`candidates` best first for `day_type` (see the module docstring)."""
    if day_type not in _SORT_KEYS:
        raise ValueError(f"unknown day type {day_type!r}; valid day types: {', '.join(DAY_TYPES)}")
    if day_type == "negative":
        candidates = [d for d in candidates if d.negative_quarter_hours > 0]
    return sorted(candidates, key=_SORT_KEYS[day_type])


def pick_day_types(candidates: Sequence[D], day_types: Sequence[str] = DAY_TYPES) -> list[tuple[str, D]]:
    """One distinct day per type as (label, day), in the order of `day_types`.

    The label is the type whose ranking gave the day: the fallback type when a slot was filled from
    FALLBACK_TYPES. A slot with no day left in either ranking (fewer candidates than types) stays empty.
    """
    picked: list[tuple[str, D]] = []
    taken: set[date] = set()
    for day_type in day_types:
        fallback = FALLBACK_TYPES.get(day_type)
        for label in (day_type,) if fallback is None else (day_type, fallback):
            pick = next((d for d in rank(candidates, label) if d.day not in taken), None)
            if pick is not None:
                picked.append((label, pick))
                taken.add(pick.day)
                break
    return picked
