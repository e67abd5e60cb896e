"""User price files: parsing and checking a CSV of prices into a scenario per complete day.

A file is hourly or quarter-hourly, in time order (`load_price_file` documents the columns). Whole days may be
missing (e.g. two separate weeks in one file); partial days (at the ends or next to missing days) and
daylight-saving days (one night hour, starting 00:00 .. 03:00, missing or repeated) are not used, and one
PriceFileWarning lists the unused days with the reason (`read_price_file` returns it in ``notes`` instead). A gap
or duplicate inside a day, a price beyond +-PRICE_LIMIT_PER_MWH, NaN or infinity raise PriceFileError naming file
and line.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import date, datetime, timedelta
from itertools import pairwise
from pathlib import Path

import numpy as np

from benchmark.scenarios.days import MINUTES_PER_DAY, scenario_for_day
from benchmark.scenarios.scenario import STEP_MINUTES, FloatArray, Scenario

UNKNOWN_CURRENCY = "currency"  # the label of a user's prices whose file names no currency
# Beyond any market's price limits (SIDC intraday +-9 999 EUR/MWh, ERCOT's cap 5 000 USD/MWh), so a value outside is
# a unit or decimal-separator slip rather than a price.
PRICE_LIMIT_PER_MWH = 10_000.0
# A whole day of wholesale prices within ±2 per MWh is rare; the same day priced per kWh (0.02-0.5) always is.
PER_KWH_HINT = 2.0
# Clocks change at night: a missing or repeated hour starting at 00:00 .. 03:00 marks a daylight-saving day.
DST_HOURS = range(4)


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

    @property
    def notes(self) -> list[str]:
        """What the user should hear about the file: the unused days (`note`) when there are any, and a hint when
        every price of some day is so small that the file may be in currency/kWh."""
        notes = [self.note] if self.skipped else []
        small = [s.name for s in self.scenarios if np.max(np.abs(s.prices)) <= PER_KWH_HINT]
        if small:
            notes.append(f"{self.path}: every price of {len(small)} day(s) (first {small[0]}) is within "
                         f"±{PER_KWH_HINT:g}: prices are read per MWh; if these are per kWh, multiply them by 1000 "
                         "(else those days look as if there were nothing to save)")
        return notes


def read_price_file(path: str | Path, market_name: str | None = None, *, currency: str | None = None) -> PriceFile:
    """`load_price_file` returning the skipped days and its ``notes`` instead of warning about them."""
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
    for note in loaded.notes:
        warnings.warn(note, PriceFileWarning, stacklevel=2)
    return list(loaded.scenarios)
