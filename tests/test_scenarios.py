"""Tests for benchmark.scenarios: loading, forecasts, hashing, named sets and user price files."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import warnings
from datetime import date, datetime, timedelta
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmark.scenario_selection import DAY_TYPES, pick_day_types, shift_value
from benchmark.scenarios import (
    DEFAULT_MARKET,
    DEFAULT_SET_MARKETS,
    MARKETS,
    PRICE_DIR,
    SCENARIO_SETS,
    SPLITS,
    MixedSet,
    PriceFileError,
    PriceFileWarning,
    Scenario,
    SkippedDays,
    build_set,
    daily_grid,
    day_type_of,
    get_set,
    list_sets,
    load_market_scenarios,
    load_price_file,
    market_days,
    read_price_file,
    resolve_scenarios,
    set_day_types,
    set_summary,
)

# --------------------------------------------------------------------------------------------- helpers


def raw_series(market: str) -> dict[datetime, float]:
    """The bundled file read independently of the module (first value of a repeated timestamp)."""
    spec = MARKETS[market]
    out: dict[datetime, float] = {}
    with (PRICE_DIR / spec.file).open(newline="") as fh:
        for row in csv.DictReader(fh):
            out.setdefault(datetime.fromisoformat(row["timestamp"]), float(row[spec.column]))
    return out


@cache
def raw_complete_days(market: str) -> dict[date, np.ndarray]:
    """The bundled file's complete days by pandas, independently of the module: exactly one finite value on every
    slot of the day's regular grid (so the Belgian DST days, 23 or 25 rows, drop out), in slot order."""
    spec = MARKETS[market]
    frame = pd.read_csv(PRICE_DIR / spec.file, usecols=["timestamp", spec.column])
    stamps = pd.to_datetime(frame["timestamp"], format="ISO8601")
    frame = frame.assign(day=stamps.dt.date, minute=stamps.dt.hour * 60 + stamps.dt.minute)
    slots = 24 * 60 // spec.resolution_minutes
    out: dict[date, np.ndarray] = {}
    for day, rows in frame.groupby("day"):
        on_grid = bool((rows["minute"] % spec.resolution_minutes == 0).all())
        if len(rows) == slots and rows["minute"].is_unique and on_grid and np.isfinite(rows[spec.column]).all():
            out[day] = rows.sort_values("minute")[spec.column].to_numpy(dtype=float)
    return out


# The train/test split as the module docstring documents it.
DOCUMENTED_SPLITS = {
    "epex_da": ((date(2023, 1, 1), date(2023, 12, 31)), (date(2024, 1, 1), date(2024, 12, 31))),
    "epex_id3": ((date(2023, 1, 1), date(2023, 12, 31)), (date(2024, 1, 1), date(2024, 12, 31))),
    "belgium_da": ((date(2022, 7, 1), date(2023, 6, 30)), (date(2023, 7, 1), date(2024, 7, 29))),
    "ercot_dam": ((date(2024, 6, 1), date(2024, 11, 30)), (date(2024, 12, 1), date(2025, 3, 27))),
    "ercot_rtm": ((date(2024, 6, 1), date(2024, 11, 30)), (date(2024, 12, 1), date(2025, 3, 27))),
}


def make_scenario(**overrides: object) -> Scenario:
    values = {
        "market": "test",
        "day": date(2024, 3, 5),
        "currency": "EUR",
        "prices": np.arange(96, dtype=float),
        "lookahead_prices": np.arange(100, 148, dtype=float),
        "previous_day_prices": np.arange(200, 296, dtype=float),
    }
    values.update(overrides)
    return Scenario(**values)  # type: ignore[arg-type]


def write_csv(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def hourly_lines(start: datetime, prices: list[float]) -> list[str]:
    return [f"{(start + timedelta(hours=i)).isoformat(timespec='minutes')},{p}" for i, p in enumerate(prices)]


START = datetime(2024, 3, 5)


# --------------------------------------------------------------------------------------------- loading


def test_hourly_values_are_held_over_four_quarter_hours() -> None:
    raw = raw_series("epex_da")
    scenario = load_market_scenarios("epex_da", date(2024, 3, 5), date(2024, 3, 5))[0]
    expected = [raw[datetime(2024, 3, 5, h)] for h in range(24)]
    assert scenario.prices.shape == (96,)
    np.testing.assert_array_equal(scenario.prices, np.repeat(expected, 4))


def test_quarter_hour_market_is_taken_as_is() -> None:
    raw = raw_series("ercot_rtm")
    scenario = load_market_scenarios("ercot_rtm", date(2025, 1, 10), date(2025, 1, 10))[0]
    expected = [raw[datetime(2025, 1, 10) + timedelta(minutes=15 * k)] for k in range(96)]
    np.testing.assert_array_equal(scenario.prices, expected)
    assert scenario.currency == "USD"


def test_lookahead_is_next_days_real_prices_and_previous_day_is_yesterday() -> None:
    raw = raw_series("epex_da")
    scenario = load_market_scenarios("epex_da", date(2024, 3, 5), date(2024, 3, 5))[0]
    next_morning = [raw[datetime(2024, 3, 6, h)] for h in range(12)]
    yesterday = [raw[datetime(2024, 3, 4, h)] for h in range(24)]
    np.testing.assert_array_equal(scenario.lookahead_prices, np.repeat(next_morning, 4))
    np.testing.assert_array_equal(scenario.previous_day_prices, np.repeat(yesterday, 4))


def test_missing_neighbours_fall_back_to_the_day_itself() -> None:
    days = market_days("epex_da")
    first = load_market_scenarios("epex_da", end=min(days))[0]
    last = load_market_scenarios("epex_da", start=max(days))[0]
    np.testing.assert_array_equal(first.previous_day_prices, first.prices)
    np.testing.assert_array_equal(last.lookahead_prices, last.prices[48:])


def test_dst_days_with_repeated_or_skipped_hour_are_dropped() -> None:
    days = market_days("belgium_da")
    assert date(2023, 3, 26) not in days  # 23 hours
    assert date(2023, 10, 29) not in days  # 02:00 repeated
    assert date(2023, 3, 25) in days and date(2023, 10, 30) in days
    before = load_market_scenarios("belgium_da", date(2023, 3, 25), date(2023, 3, 25))[0]
    np.testing.assert_array_equal(before.lookahead_prices, before.prices[48:])


def test_daily_grid_completeness_rules() -> None:
    hours = np.arange("2024-01-01T00:00", "2024-01-03T00:00", 60, dtype="datetime64[m]")
    values = np.arange(hours.size, dtype=float)
    assert len(daily_grid(hours, values, 60)) == 2
    repeated = np.insert(hours, 3, hours[2])  # day 1 gets a repeated 02:00
    assert list(daily_grid(repeated, np.insert(values, 3, -1.0), 60)) == [date(2024, 1, 2)]
    assert list(daily_grid(np.delete(hours, 30), np.delete(values, 30), 60)) == [date(2024, 1, 1)]
    with_nan = values.copy()
    with_nan[5] = np.nan
    assert list(daily_grid(hours, with_nan, 60)) == [date(2024, 1, 2)]


def test_negative_prices_and_spikes_are_kept() -> None:
    prices = np.concatenate([s.prices for s in load_market_scenarios("epex_da")])
    raw = np.array(list(raw_series("epex_da").values()))
    assert prices.min() == raw.min() < 0
    assert prices.max() == raw.max()


# --------------------------------------------------------------------------------------------- scenario


def test_forecast_perfect_equals_actual() -> None:
    scenario = get_set("default")[0]
    np.testing.assert_array_equal(scenario.forecast(0, 144), scenario.actual_prices)
    np.testing.assert_array_equal(scenario.forecast(90, 54), scenario.actual_prices[90:])
    np.testing.assert_array_equal(scenario.forecast(10, 48), scenario.actual_prices[10:58])


def test_forecast_persistence_is_price_24h_earlier() -> None:
    scenario = make_scenario(forecast_kind="persistence")
    np.testing.assert_array_equal(scenario.forecast(0, 96), scenario.previous_day_prices)
    np.testing.assert_array_equal(scenario.forecast(80, 30)[:16], scenario.previous_day_prices[80:])
    np.testing.assert_array_equal(scenario.forecast(80, 30)[16:], scenario.prices[:14])


def test_forecast_noisy_is_deterministic_per_seed_and_exact_now() -> None:
    scenario = make_scenario(forecast_kind="noisy", forecast_seed=3)
    first = scenario.forecast(20, 60)
    np.testing.assert_array_equal(first, scenario.forecast(20, 60))
    np.testing.assert_array_equal(
        first, make_scenario(forecast_kind="noisy", forecast_seed=3).forecast(20, 60)
    )
    np.testing.assert_array_equal(scenario.forecast(20, 10), first[:10])  # horizon only truncates
    assert first[0] == scenario.prices[20]
    assert not np.array_equal(first, scenario.with_forecast("noisy", 4).forecast(20, 60))
    assert not np.array_equal(first, scenario.forecast(21, 60))
    other_day = make_scenario(forecast_kind="noisy", forecast_seed=3, day=date(2024, 3, 6))
    assert not np.array_equal(first, other_day.forecast(20, 60))  # same prices, the day seeds the noise


def test_forecast_noisy_error_std_grows_with_sqrt_lead_time() -> None:
    base = make_scenario(forecast_kind="noisy", noise_eur_per_mwh_per_sqrt_h=5.0)
    errors = np.array(
        [
            base.with_forecast("noisy", seed).forecast(step, 48) - base.actual_prices[step : step + 48]
            for seed in range(40)
            for step in range(96)
        ]
    )
    std = errors.std(axis=0)
    expected = 5.0 * np.sqrt(np.arange(48) * 0.25)
    assert np.all(errors[:, 0] == 0.0)
    np.testing.assert_allclose(std[1:], expected[1:], rtol=0.06)
    assert std[4] < std[16] < std[47]
    assert abs(errors[:, 1:].mean()) < 0.2  # unbiased


def test_forecast_rejects_out_of_range() -> None:
    scenario = make_scenario()
    for step, horizon in [(-1, 4), (96, 4), (0, 0), (0, 145), (95, 50), (50, -3)]:
        with pytest.raises(ValueError, match=r"step|horizon"):
            scenario.forecast(step, horizon)
    assert scenario.forecast(95, 49).shape == (49,)


def test_observation_prices_are_hourly_means_of_the_forecast() -> None:
    scenario = make_scenario(forecast_kind="noisy", forecast_seed=1)
    obs = scenario.observation_prices(7)
    assert obs.shape == (12,)
    np.testing.assert_allclose(obs, scenario.forecast(7, 48).reshape(12, 4).mean(axis=1))
    np.testing.assert_allclose(
        make_scenario().observation_prices(0), np.arange(96.0)[:48].reshape(12, 4).mean(1)
    )


def test_with_forecast_returns_modified_copy() -> None:
    scenario = make_scenario()
    noisy = scenario.with_forecast("noisy", 7)
    assert (noisy.forecast_kind, noisy.forecast_seed) == ("noisy", 7)
    assert scenario.forecast_kind == "perfect"
    np.testing.assert_array_equal(noisy.prices, scenario.prices)


def test_content_hash_is_stable_and_covers_every_field() -> None:
    base = make_scenario()
    # The scheme written out for make_scenario's values: per field in declaration order, "name:length:" and the
    # payload (arrays as little-endian float64 bytes, the date in ISO form, anything else by its repr).
    payloads = [
        ("market", b"'test'"),
        ("day", b"2024-03-05"),
        ("currency", b"'EUR'"),
        ("prices", np.arange(96, dtype="<f8").tobytes()),
        ("lookahead_prices", np.arange(100, 148, dtype="<f8").tobytes()),
        ("previous_day_prices", np.arange(200, 296, dtype="<f8").tobytes()),
        ("forecast_kind", b"'perfect'"),
        ("forecast_seed", b"0"),
        ("demand_mol_s", b"18.24"),
        ("initial_tank_mol", b"1728000.0"),
        ("noise_eur_per_mwh_per_sqrt_h", b"5.0"),
        ("operating_point", b"'economic'"),
        ("inventory_price", b"'mean'"),
    ]
    digest = hashlib.sha256()
    for name, payload in payloads:
        digest.update(f"{name}:{len(payload)}:".encode() + payload)
    assert base.content_hash == make_scenario().content_hash == digest.hexdigest()[:16]
    assert len(base.content_hash) == 16
    assert base == make_scenario() and hash(base) == hash(make_scenario())
    changed = {
        "market": "other",
        "day": date(2024, 3, 6),
        "currency": "USD",
        "prices": base.prices + np.eye(96)[5],
        "lookahead_prices": base.lookahead_prices + np.eye(48)[47],
        "previous_day_prices": base.previous_day_prices - np.eye(96)[0],
        "forecast_kind": "noisy",
        "forecast_seed": 1,
        "demand_mol_s": 18.25,
        "initial_tank_mol": 1_000_000.0,
        "noise_eur_per_mwh_per_sqrt_h": 2.5,
        "operating_point": "nominal",
        "inventory_price": "median",
    }
    assert set(changed) == {f.name for f in dataclasses.fields(Scenario)}
    hashes = {dataclasses.replace(base, **{key: value}).content_hash for key, value in changed.items()}
    assert len(hashes) == len(changed) and base.content_hash not in hashes
    assert base != dataclasses.replace(base, forecast_seed=1)


def test_scenario_is_immutable_and_named() -> None:
    scenario = make_scenario()
    assert scenario.name == "test/2024-03-05"
    with pytest.raises(dataclasses.FrozenInstanceError):
        scenario.market = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        scenario.prices[0] = 1.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"prices": np.zeros(95)}, "prices must have shape"),
        ({"lookahead_prices": np.zeros(96)}, "lookahead_prices must have shape"),
        ({"previous_day_prices": np.zeros((2, 48))}, "previous_day_prices must have shape"),
        ({"prices": np.r_[np.zeros(95), np.nan]}, "prices must be finite"),
        ({"lookahead_prices": np.r_[np.zeros(47), np.inf]}, "lookahead_prices must be finite"),
        ({"forecast_kind": "oracle"}, "forecast_kind must be one of"),
        ({"forecast_seed": -1}, "forecast_seed"),
        ({"noise_eur_per_mwh_per_sqrt_h": -1.0}, "noise_eur_per_mwh_per_sqrt_h"),
        ({"day": "2024-03-05"}, "day must be"),
    ],
)
def test_scenario_validation(overrides: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_scenario(**overrides)


# --------------------------------------------------------------------------------------------- sets


@pytest.mark.parametrize("market", list(MARKETS))
def test_train_and_test_follow_the_documented_split(market: str) -> None:
    (train_start, train_end), (test_start, test_end) = DOCUMENTED_SPLITS[market]
    train, test = get_set(f"{market}:train"), get_set(f"{market}:test")
    assert train[0].day == train_start and train[-1].day == train_end
    assert test[0].day == test_start and test[-1].day == test_end
    # Every complete day of the raw file in the documented range, and no other.
    raw = raw_complete_days(market)
    assert [s.day for s in train] == [d for d in sorted(raw) if train_start <= d <= train_end]
    assert [s.day for s in test] == [d for d in sorted(raw) if test_start <= d <= test_end]
    assert not {s.day for s in train} & {s.day for s in test}
    assert all(s.market == market and s.currency == MARKETS[market].currency for s in train + test)


def test_epex_da_set_sizes_and_aliases() -> None:
    sizes = {
        name: len(get_set(name)) for name in ("train", "test", "volatile", "negative", "calm", "monthly")
    }
    assert sizes == {"train": 365, "test": 366, "volatile": 10, "negative": 10, "calm": 10, "monthly": 12}
    for name in sizes:
        assert get_set(name) == get_set(f"{DEFAULT_MARKET}:{name}")
    assert len(get_set("belgium_da:train")) == 363  # two DST days dropped
    assert len(get_set("ercot_dam:test")) == 117


@pytest.mark.parametrize("market", list(MARKETS))
def test_selected_sets_really_are_extreme(market: str) -> None:
    test = get_set(f"{market}:test")
    volatile, calm = get_set(f"{market}:volatile"), get_set(f"{market}:calm")
    negative = get_set(f"{market}:negative")
    rest_v = [s.daily_spread for s in test if s.day not in {v.day for v in volatile}]
    rest_c = [s.daily_spread for s in test if s.day not in {c.day for c in calm}]
    assert len(volatile) == len(calm) == 10
    assert min(s.daily_spread for s in volatile) >= max(rest_v)
    assert max(s.daily_spread for s in calm) <= min(rest_c)
    n_negative_days = sum(s.negative_quarter_hours > 0 for s in test)
    assert len(negative) == min(10, n_negative_days)
    assert all(s.negative_quarter_hours > 0 and np.any(s.prices < 0) for s in negative)
    rest_n = [s.negative_quarter_hours for s in test if s.day not in {n.day for n in negative}]
    assert min(s.negative_quarter_hours for s in negative) >= max(rest_n)
    for subset in (volatile, calm, negative):
        assert [s.day for s in subset] == sorted(s.day for s in subset)
        assert set(subset) <= set(test)


def test_monthly_set_takes_first_day_from_the_15th() -> None:
    assert [s.day for s in get_set("monthly")] == [date(2024, m, 15) for m in range(1, 13)]
    assert [s.day for s in get_set("ercot_rtm:monthly")] == [
        date(2024, 12, 15),
        date(2025, 1, 15),
        date(2025, 2, 15),
        date(2025, 3, 15),
    ]


def test_epex3_set_covers_three_regimes() -> None:
    # Expected from the raw hourly rows of the documented test year: in turn the largest spread, the most negative
    # hours and the smallest spread, each the best-ranked day (earlier date on ties) not yet taken.
    raw = {d: p for d, p in raw_complete_days("epex_da").items() if d.year == 2024}
    spread = {d: p.max() - p.min() for d, p in raw.items()}
    negative_hours = {d: int(np.sum(p < 0)) for d, p in raw.items()}
    rankings = [
        sorted(raw, key=lambda d: (-spread[d], d)),
        sorted((d for d in raw if negative_hours[d]), key=lambda d: (-negative_hours[d], d)),
        sorted(raw, key=lambda d: (spread[d], d)),
    ]
    expected: list[date] = []
    for ranked in rankings:
        expected.append(next(d for d in ranked if d not in expected))
    epex3 = get_set("epex3")
    assert [s.day for s in epex3] == sorted(expected)
    for s in epex3:
        np.testing.assert_array_equal(s.prices, np.repeat(raw[s.day], 4))


def pair_shift_value(prices: np.ndarray) -> float:
    """shift_value written out pair by pair, independently of the vectorised one."""
    ordered = sorted(float(p) for p in prices)
    pairs = zip(reversed(ordered), ordered[: len(ordered) // 2], strict=False)
    return sum(max(0.0, 17.7 * high - 37.4 * low) for high, low in pairs)


def test_shift_value_pays_only_above_the_plants_price_ratio() -> None:
    assert shift_value([10.0] * 48 + [30.0] * 48) == pytest.approx(48 * (17.7 * 30 - 37.4 * 10))
    assert shift_value([10.0] * 48 + [21.0] * 48) == 0.0  # 21 / 10 < 37.4 / 17.7 = 2.11
    assert shift_value([-10.0] * 48 + [0.0] * 48) == pytest.approx(48 * 374.0)  # paid to take power
    mixed = np.array([5.0, 50.0, 7.0, 12.0, 100.0, -3.0])
    # Pairs (100, -3), (50, 5), (12, 7): only the first two pay.
    assert shift_value(mixed) == pytest.approx(17.7 * 100 + 37.4 * 3 + 17.7 * 50 - 37.4 * 5)
    assert shift_value(np.full(96, 42.0)) == 0.0


def day_with(day: int, low: float, high: float, n_high: int = 48) -> Scenario:
    """A day of 2024-05 priced `low`, with its first `n_high` quarter hours at `high`."""
    prices = np.full(96, low)
    prices[:n_high] = high
    return make_scenario(day=date(2024, 5, day), prices=prices)


def test_pick_day_types_resolves_collisions_in_type_order() -> None:
    spike = day_with(1, 10.0, 200.0, 48)  # largest spread and largest shift value
    broad = day_with(2, 20.0, 150.0, 48)  # second on both
    flat = day_with(3, 30.0, 31.0)
    flatter = day_with(4, 30.0, 30.5)
    negative = day_with(5, -5.0, 40.0, 90)  # six negative quarter hours
    labels = {s.day.day: t for t, s in pick_day_types([spike, broad, flat, flatter, negative])}
    assert labels == {1: "volatile", 5: "negative", 4: "calm", 2: "opportunity"}


def test_pick_day_types_without_negative_prices_takes_another_opportunity_day() -> None:
    days = [day_with(1, 10.0, 200.0), day_with(2, 20.0, 150.0), day_with(3, 20.0, 120.0), day_with(4, 30.0, 30.5)]
    picks = [(t, s.day.day) for t, s in pick_day_types(days)]
    assert picks == [("volatile", 1), ("opportunity", 2), ("calm", 4), ("opportunity", 3)]


def test_default_set_spans_markets_and_day_types_of_the_test_split() -> None:
    default = get_set("default")
    assert len(default) >= 12 and len(set(default)) == len(default)
    assert {s.market for s in default} == set(DEFAULT_SET_MARKETS)
    assert len({MARKETS[m].file for m in DEFAULT_SET_MARKETS}) == 4  # one market per bundled file
    for s in default:
        split = SPLITS[s.market]
        assert split.test_start <= s.day <= split.test_end
    types = set_day_types("default")
    assert set(types) == {s.name for s in default} and set(types.values()) == set(DAY_TYPES)
    assert [s.name for s in build_set(SCENARIO_SETS["default"])] == [s.name for s in default]  # rebuilt afresh
    assert [s.market for s in default] == sorted((s.market for s in default), key=DEFAULT_SET_MARKETS.index)


@pytest.mark.parametrize("market", DEFAULT_SET_MARKETS)
def test_default_set_follows_the_day_type_rule(market: str) -> None:
    test = get_set(f"{market}:test")
    picks = {day_type_of(s): s for s in get_set("default") if s.market == market}
    assert len(picks) == 4 and all(s in set(test) for s in picks.values())
    # The rule restated: volatile, negative, calm, opportunity in turn, each the best day not yet taken.
    taken: set[date] = set()
    rankings = {
        "volatile": sorted(test, key=lambda s: (-s.daily_spread, s.day)),
        "negative": sorted((s for s in test if np.any(s.prices < 0)), key=lambda s: (-np.sum(s.prices < 0), s.day)),
        "calm": sorted(test, key=lambda s: (s.daily_spread, s.day)),
        "opportunity": sorted(test, key=lambda s: (-pair_shift_value(s.prices), s.day)),
    }
    assert rankings["negative"], "every default market has a negative-price test day"
    for day_type, ranked in rankings.items():
        expected = next(s for s in ranked if s.day not in taken)
        taken.add(expected.day)
        assert picks[day_type] == expected, day_type


def test_day_types_are_the_same_in_every_set() -> None:
    default = get_set("default")
    for day_type in DAY_TYPES:
        assert get_set(f"mixed:{day_type}") == [s for s in default if day_type_of(s) == day_type]
    assert set_day_types("epex3") == {s.name: day_type_of(s.name) for s in get_set("epex3")}
    assert sorted(set_day_types("epex3").values()) == ["calm", "negative", "volatile"]
    assert day_type_of("epex_da/2024-01-02") is None  # a test day of no type
    assert day_type_of("mine/2024-07-07") is None  # not a bundled market
    negative = get_set("mixed:negative")[0]
    assert day_type_of(negative) == "negative"
    assert day_type_of(dataclasses.replace(negative, prices=negative.prices + 1.0)) is None  # other prices
    with pytest.raises(ValueError, match="unknown day type 'windy'"):
        MixedSet("x", "x", ("epex_da",), ("windy",))
    assert set_day_types("epex_da:train") == {}


def test_set_building_is_deterministic_and_listed() -> None:
    names = list_sets()
    assert names == list(SCENARIO_SETS)
    for required in ("default", "epex3", "train", "test", "volatile", "negative", "calm", "monthly"):
        assert required in names
    for market in MARKETS:
        for kind in ("train", "test", "volatile", "negative", "calm", "monthly"):
            assert f"{market}:{kind}" in names
    assert [s.content_hash for s in get_set("volatile")] == [s.content_hash for s in get_set("volatile")]


def test_set_summary_reports_statistics() -> None:
    summary = set_summary("epex3")
    prices = np.concatenate([s.prices for s in get_set("epex3")])
    assert summary["size"] == 3 and summary["market"] == "epex_da" and summary["currency"] == "EUR"
    assert summary["min"] == prices.min() and summary["max"] == prices.max()
    assert summary["negative_share"] == pytest.approx(np.mean(prices < 0))
    assert summary["first_day"] <= summary["last_day"]
    mixed = set_summary("default")
    assert set(str(mixed["market"]).split(",")) == set(DEFAULT_SET_MARKETS)
    assert set(str(mixed["currency"]).split(",")) == {"EUR", "USD"}


def test_unknown_set_error_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="unknown scenario set 'nope'") as err:
        get_set("nope")
    assert "epex_da:volatile" in str(err.value) and "default" in str(err.value)
    with pytest.raises(ValueError, match="valid set names"):
        resolve_scenarios("missing_file.csv")


# --------------------------------------------------------------------------------------------- user files


def test_user_hourly_file_with_negative_prices(tmp_path: Path) -> None:
    prices = [float(h - 30) for h in range(72)]
    path = write_csv(tmp_path / "mine.csv", ["timestamp,price", *hourly_lines(START, prices)])
    scenarios = load_price_file(path)
    assert [s.name for s in scenarios] == ["mine/2024-03-05", "mine/2024-03-06", "mine/2024-03-07"]
    np.testing.assert_array_equal(scenarios[0].prices, np.repeat(prices[:24], 4))
    np.testing.assert_array_equal(scenarios[0].lookahead_prices, np.repeat(prices[24:36], 4))
    np.testing.assert_array_equal(scenarios[1].previous_day_prices, scenarios[0].prices)
    np.testing.assert_array_equal(scenarios[2].lookahead_prices, scenarios[2].prices[48:])
    assert scenarios[0].negative_quarter_hours == 96
    assert load_price_file(path, "custom")[0].market == "custom"


def test_user_quarter_hour_file_drops_partial_days(tmp_path: Path) -> None:
    start = START + timedelta(hours=6)  # first day is partial
    stamps = [start + timedelta(minutes=15 * k) for k in range(18 * 4 + 96)]
    lines = ["price,timestamp"] + [f"{0.5 * k},{t.isoformat(sep=' ')}" for k, t in enumerate(stamps)]
    with pytest.warns(PriceFileWarning, match=r"2024-03-05 \(partial, first value at 06:00\)"):
        scenarios = load_price_file(write_csv(tmp_path / "qh.csv", lines))
    assert [s.day for s in scenarios] == [date(2024, 3, 6)]
    np.testing.assert_array_equal(scenarios[0].prices, 0.5 * np.arange(72, 168))


def test_resolve_scenarios_accepts_file_paths_and_set_names(tmp_path: Path) -> None:
    path = write_csv(tmp_path / "p.csv", ["timestamp,price", *hourly_lines(START, [1.0] * 24)])
    assert resolve_scenarios(str(path)) == load_price_file(path)
    assert resolve_scenarios(path)[0].day == date(2024, 3, 5)
    assert resolve_scenarios("default") == get_set("default")
    assert set_summary(str(path))["size"] == 1


DAY = hourly_lines(START, [10.0] * 24)


@pytest.mark.parametrize(
    ("lines", "line", "problem"),
    [
        ([], 1, "file is empty"),
        (["timestamp,value", *DAY], 1, "missing column 'price'"),
        (["time,price", *DAY], 1, "missing column 'timestamp'"),
        (["timestamp,price", *DAY[:4], "2024-03-05 4pm,1.0", *DAY[5:]], 6, "cannot parse timestamp"),
        (["timestamp,price", *DAY[:6], "2024-03-05T06:00,abc", *DAY[7:]], 8, "price 'abc' is not a number"),
        (["timestamp,price", *DAY[:6], "2024-03-05T06:00,nan", *DAY[7:]], 8, "not finite"),
        (["timestamp,price", *DAY[:6], "2024-03-05T06:00,inf", *DAY[7:]], 8, "not finite"),
        (["timestamp,price", *DAY[:6], "2024-03-05T06:00,", *DAY[7:]], 8, "price '' is not a number"),
        (["timestamp,price", *DAY[:6], "2024-03-05T06:00,10000.5", *DAY[7:]], 8, "price 10000.5 is outside"),
        (["timestamp,price", *DAY[:2], "2024-03-05T02:00,-12000", *DAY[3:]], 4, "price -12000 is outside"),
        (["timestamp,price", *DAY[:9], *DAY[10:]], 11, "gap in timestamps"),
        (["timestamp,price", *DAY[:9], DAY[8], *DAY[9:]], 11, "duplicate timestamp 2024-03-05T08:00"),
        (["timestamp,price", *DAY[:3], "2024-03-05T02:30,1", *DAY[3:]], 5, "irregular spacing"),
        (["timestamp,price", *DAY[:5], DAY[2], *DAY[5:]], 7, "duplicate timestamp"),
        (["timestamp,price", *DAY[:5], DAY[6], DAY[5], *DAY[7:]], 8, "earlier than"),
        (["timestamp,price", *DAY[:23]], 24, "too short for one complete day"),
        (["timestamp,price"], 1, "too short for one complete day"),
        (["timestamp,price", *hourly_lines(START + timedelta(hours=1), [1.0] * 24)], 25, "too short"),
        (
            ["timestamp,price", *[f"2024-03-05T{h // 2:02d}:{30 * (h % 2):02d},1" for h in range(48)]],
            3,
            "irregular spacing",
        ),
        (["timestamp,price", DAY[0] + ",x", *DAY[1:]], 2, "expected 2 fields, found 3"),
        (["timestamp,price", "2024-03-05T00:00+01:00,1", *DAY[1:]], 2, "UTC offset"),
    ],
)
def test_malformed_user_files(tmp_path: Path, lines: list[str], line: int, problem: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + ("\n" if lines else ""), encoding="utf-8")
    with pytest.raises(PriceFileError) as err:
        load_price_file(path)
    assert err.value.line == line
    assert problem in str(err.value)
    assert str(path) in str(err.value) and f"line {line}" in str(err.value)
    assert isinstance(err.value, ValueError)


def test_gap_in_quarter_hour_file_is_reported(tmp_path: Path) -> None:
    stamps = [START + timedelta(minutes=15 * k) for k in range(96) if k != 50]
    lines = ["timestamp,price", *[f"{t.isoformat()},1.5" for t in stamps]]
    with pytest.raises(PriceFileError, match=r"line 52: gap in timestamps.*1 value\(s\) missing at 15 min"):
        load_price_file(write_csv(tmp_path / "gap.csv", lines))


# --------------------------------------------------------------------------------------------- user files with holes


def hourly_days(first: date, n_days: int, base: float) -> tuple[list[str], dict[date, list[float]]]:
    """`n_days` complete hourly days from `first`, priced base + 100 * day index + hour, and their prices."""
    prices = {first + timedelta(days=d): [base + 100.0 * d + h for h in range(24)] for d in range(n_days)}
    lines = [line for day, p in prices.items() for line in hourly_lines(datetime.combine(day, datetime.min.time()), p)]
    return lines, prices


def test_two_weeks_with_missing_days_between_load_every_complete_day(tmp_path: Path) -> None:
    week1, prices1 = hourly_days(date(2024, 3, 4), 7, 1000.0)
    week2, prices2 = hourly_days(date(2024, 3, 18), 7, 3000.0)
    path = write_csv(tmp_path / "weeks.csv", ["timestamp,price", *week1, *week2])
    note = r"14 complete day\(s\) used; not used: 2024-03-11 \.\. 2024-03-17 \(no data\)$"
    with pytest.warns(PriceFileWarning, match=note):
        scenarios = load_price_file(path)
    expected = {**prices1, **prices2}
    assert [s.day for s in scenarios] == sorted(expected)
    for s in scenarios:
        np.testing.assert_array_equal(s.prices, np.repeat(expected[s.day], 4))
    by_day = {s.day: s for s in scenarios}
    # Neighbours across the hole are missing: the fall-backs apply, inside each week the real neighbours.
    np.testing.assert_array_equal(by_day[date(2024, 3, 10)].lookahead_prices, by_day[date(2024, 3, 10)].prices[48:])
    np.testing.assert_array_equal(by_day[date(2024, 3, 18)].previous_day_prices, by_day[date(2024, 3, 18)].prices)
    np.testing.assert_array_equal(by_day[date(2024, 3, 19)].previous_day_prices, by_day[date(2024, 3, 18)].prices)
    loaded = read_price_file(path)
    assert loaded.skipped == (SkippedDays(date(2024, 3, 11), date(2024, 3, 17), "no data"),)
    assert list(loaded.scenarios) == scenarios


def test_partial_days_next_to_a_hole_and_at_the_ends_are_skipped_with_a_note(tmp_path: Path) -> None:
    # Quarter hours from 2024-03-04 06:00 to 2024-03-06 11:45, then from 2024-03-09 13:00 to 2024-03-11 00:45.
    first = [datetime(2024, 3, 4, 6) + timedelta(minutes=15 * k) for k in range(4 * (18 + 24 + 12))]
    second = [datetime(2024, 3, 9, 13) + timedelta(minutes=15 * k) for k in range(4 * (11 + 24 + 1))]
    lines = ["timestamp,price", *[f"{t.isoformat()},{t.hour + t.minute / 60}" for t in first + second]]
    loaded = read_price_file(write_csv(tmp_path / "qh.csv", lines))
    assert [s.day for s in loaded.scenarios] == [date(2024, 3, 5), date(2024, 3, 10)]
    np.testing.assert_array_equal(loaded.scenarios[0].prices, np.arange(96) / 4)
    assert [str(s) for s in loaded.skipped] == [
        "2024-03-04 (partial, first value at 06:00)",
        "2024-03-06 (partial, last value at 11:45)",
        "2024-03-07 .. 2024-03-08 (no data)",
        "2024-03-09 (partial, first value at 13:00)",
        "2024-03-11 (partial, last value at 00:45)",
    ]
    with pytest.warns(PriceFileWarning) as record:
        assert len(load_price_file(tmp_path / "qh.csv")) == 2
    assert len(record) == 1 and str(record[0].message) == loaded.note
    assert all(str(s) in loaded.note for s in loaded.skipped)


def test_complete_file_loads_without_a_warning(tmp_path: Path) -> None:
    lines, _ = hourly_days(date(2024, 3, 4), 3, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(load_price_file(write_csv(tmp_path / "ok.csv", ["timestamp,price", *lines]))) == 3


def test_daylight_saving_days_are_skipped_with_a_note(tmp_path: Path) -> None:
    lines, _ = hourly_days(date(2024, 3, 30), 3, 0.0)  # 2024-03-31 loses 02:00, 2024-10-27 repeats it
    spring = [line for line in lines if not line.startswith("2024-03-31T02:00")]
    autumn_days, _ = hourly_days(date(2024, 10, 26), 3, 0.0)
    repeat = autumn_days.index("2024-10-27T02:00,102.0")
    autumn = [*autumn_days[: repeat + 1], "2024-10-27T02:00,2.5", *autumn_days[repeat + 1 :]]
    loaded = read_price_file(write_csv(tmp_path / "dst.csv", ["timestamp,price", *spring, *autumn]))
    assert [s.day for s in loaded.scenarios] == [date(2024, 3, 30), date(2024, 4, 1), date(2024, 10, 26),
                                                  date(2024, 10, 28)]
    reasons = {s.first: s.reason for s in loaded.skipped if s.reason != "no data"}
    assert reasons == {
        date(2024, 3, 31): "daylight saving, 23 h: no 02:00 hour",
        date(2024, 10, 27): "daylight saving, 25 h: the 02:00 hour twice",
    }


def test_quarter_hour_daylight_saving_repeat_is_a_whole_hour(tmp_path: Path) -> None:
    day = [datetime(2024, 10, 27) + timedelta(minutes=15 * k) for k in range(96)]
    hour = day[8:12]  # 02:00 .. 02:45
    stamps = [datetime(2024, 10, 26) + timedelta(minutes=15 * k) for k in range(96)] + day[:12] + hour + day[12:]
    lines = ["timestamp,price", *[f"{t.isoformat()},1" for t in stamps]]
    loaded = read_price_file(write_csv(tmp_path / "dst.csv", lines))
    assert [s.day for s in loaded.scenarios] == [date(2024, 10, 26)]
    assert "25 h" in loaded.skipped[0].reason
    half = ["timestamp,price", *[f"{t.isoformat()},1" for t in day[:12] + hour[:2] + day[12:]]]
    with pytest.raises(PriceFileError) as err:  # half an hour repeated is no clock change
        load_price_file(write_csv(tmp_path / "half.csv", half))
    assert err.value.line == 14 and "duplicate timestamp 2024-10-27T02:00" in str(err.value)


def test_gap_inside_a_day_of_a_file_with_holes_is_an_error(tmp_path: Path) -> None:
    week1, _ = hourly_days(date(2024, 3, 4), 7, 0.0)
    week2, _ = hourly_days(date(2024, 3, 18), 7, 0.0)
    hole = week2.index("2024-03-20T10:00,210.0")
    lines = ["timestamp,price", *week1, *week2[:hole], *week2[hole + 2 :]]  # 10:00 and 11:00 missing
    line = 1 + len(week1) + hole + 1  # header, week 1, week 2 up to the hole, then the row after it
    with pytest.raises(PriceFileError, match=rf"line {line}: gap in timestamps: 2024-03-20T12:00(:00)? follows") as err:
        load_price_file(write_csv(tmp_path / "hole.csv", lines))
    assert "2 value(s) missing at 1 h spacing" in str(err.value) and "hole.csv" in str(err.value)


def test_prices_at_the_plausibility_limit_are_accepted(tmp_path: Path) -> None:
    prices = [10_000.0, -10_000.0] + [0.0] * 22
    (scenario,) = load_price_file(write_csv(tmp_path / "edge.csv", ["timestamp,price", *hourly_lines(START, prices)]))
    assert scenario.prices.max() == 10_000.0 and scenario.prices.min() == -10_000.0
