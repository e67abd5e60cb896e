"""Tests for benchmark.scenarios: loading, forecasts, hashing, named sets and user price files."""

from __future__ import annotations

import csv
import dataclasses
from datetime import date, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from benchmark.scenarios import (
    DEFAULT_MARKET,
    MARKETS,
    PRICE_DIR,
    SCENARIO_SETS,
    SPLITS,
    PriceFileError,
    Scenario,
    daily_grid,
    get_set,
    list_sets,
    load_market_scenarios,
    load_price_file,
    market_days,
    resolve_scenarios,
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
    assert base.content_hash == make_scenario().content_hash == "b6d129a1e4d585d7"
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
    split = SPLITS[market]
    train, test = get_set(f"{market}:train"), get_set(f"{market}:test")
    assert train[0].day == split.train_start and train[-1].day == split.train_end
    assert test[0].day == split.test_start and test[-1].day == split.test_end
    assert all(split.train_start <= s.day <= split.train_end for s in train)
    assert all(split.test_start <= s.day <= split.test_end for s in test)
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


def test_default_set_covers_three_regimes() -> None:
    test = get_set("test")
    default = get_set("default")
    assert len(default) == 3 and len({s.day for s in default}) == 3
    most_volatile = max(test, key=lambda s: (s.daily_spread, -s.day.toordinal()))
    most_negative = max(test, key=lambda s: (s.negative_quarter_hours, -s.day.toordinal()))
    calmest = min(test, key=lambda s: (s.daily_spread, s.day))
    assert set(default) == {most_volatile, most_negative, calmest}


def test_set_building_is_deterministic_and_listed() -> None:
    names = list_sets()
    assert names == list(SCENARIO_SETS)
    for required in ("default", "train", "test", "volatile", "negative", "calm", "monthly"):
        assert required in names
    for market in MARKETS:
        for kind in ("train", "test", "volatile", "negative", "calm", "monthly"):
            assert f"{market}:{kind}" in names
    assert [s.content_hash for s in get_set("volatile")] == [s.content_hash for s in get_set("volatile")]


def test_set_summary_reports_statistics() -> None:
    summary = set_summary("default")
    prices = np.concatenate([s.prices for s in get_set("default")])
    assert summary["size"] == 3 and summary["market"] == "epex_da" and summary["currency"] == "EUR"
    assert summary["min"] == prices.min() and summary["max"] == prices.max()
    assert summary["negative_share"] == pytest.approx(np.mean(prices < 0))
    assert summary["first_day"] <= summary["last_day"]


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
