"""The scorer: KPIs from trajectories, KPIs relative to each day's references, statistics across days and seeds.

Expected values are computed independently of the code under test: by hand from the stated formulas, or with
a plain numpy/scipy implementation of the statistic.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, path_constraint
from benchmark.metrics import (
    CELL_KPI_COLUMNS,
    DERIVED_KPI_COLUMNS,
    EXTRA_KPI_COLUMNS,
    KPI_COLUMNS,
    MIN_DAYS_FOR_CI,
    InventoryRates,
    aggregate,
    bootstrap_ci,
    cell_kpis,
    derive_relative_kpis,
    inventory_price,
    inventory_value,
    iqm,
    iqm_interval,
    power_price_correlation,
    violation_kpis,
)

DT = 900.0
# J/mol, the order of the economic steady state's: a tank surplus saves 16 kJ/mol, a shortfall costs 37 kJ/mol.
RATES = InventoryRates(tank_surplus_j_per_mol=16_000.0, tank_shortfall_j_per_mol=37_000.0,
                       sump_surplus_j_per_mol=600.0, sump_shortfall_j_per_mol=2_200.0)
SUMP0 = 1e4


def _trajectory(n: int = 96, **overrides) -> pd.DataFrame:
    base = {
        "price": np.full(n, 50.0),
        "p_net_w": np.full(n, 300e3),
        "impurity_ppm": np.full(n, 600.0),
        "dt_irc_k": np.full(n, 3.3),
        "n_tank_mol": np.full(n, TERMINAL_TANK_MOL),
        "sump_holdup_mol": np.full(n, SUMP0),
        "solve_time_s": np.linspace(0.001, 0.1, n),
        "solver_failed": np.zeros(n, dtype=bool),
        "solved": np.ones(n, dtype=bool),
    }
    base.update(overrides)
    frame = pd.DataFrame(base)
    frame["step_cost"] = frame["price"] * frame["p_net_w"] * DT / 3.6e9
    return frame


def _kpis(trajectory: pd.DataFrame) -> dict[str, float]:
    return cell_kpis(trajectory, DT, rates=RATES, initial_sump_mol=SUMP0)


# --- per-cell KPIs ----------------------------------------------------------------------------------------------


def test_column_lists_keep_the_contract_order_and_split_cell_from_derived():
    viol = [f"viol_{c}_{k}" for c in ("impurity", "dt_irc", "tank", "sump") for k in ("integral", "max", "time_s")]
    assert list(KPI_COLUMNS) == ["cost", "savings_pct", "gap_pct", "energy_mwh", "terminal_dev_mol",
                                 "terminal_dev_pct", *viol, "solve_p50_s", "solve_p95_s", "solver_failures"]
    assert EXTRA_KPI_COLUMNS[:3] == ("solve_max_s", "power_price_corr", "n_steps")
    everything = (*KPI_COLUMNS, *EXTRA_KPI_COLUMNS)
    assert len(set(everything)) == len(everything)
    assert set(CELL_KPI_COLUMNS) | set(DERIVED_KPI_COLUMNS) == set(everything)
    assert not set(CELL_KPI_COLUMNS) & set(DERIVED_KPI_COLUMNS)
    assert set(_kpis(_trajectory())) == set(CELL_KPI_COLUMNS)  # nothing relative is frozen into a cell


def test_violations_are_integral_max_and_time_outside_the_bounds():
    impurity = np.full(96, 600.0)
    impurity[10:14] = [1600.0, 1700.0, 1500.0, 1499.0]  # exactly on the bound is not a violation
    dt_irc = np.full(96, 3.3)
    dt_irc[50] = 1.5
    dt_irc[60] = 5.0 + 1e-4  # a numerical hair outside: in the integral, not in the time
    kpis = violation_kpis(_trajectory(impurity_ppm=impurity, dt_irc_k=dt_irc), DT)
    assert kpis["viol_impurity_integral"] == pytest.approx((100 + 200) * DT)
    assert kpis["viol_impurity_max"] == pytest.approx(200.0)
    assert kpis["viol_impurity_time_s"] == 2 * DT
    assert kpis["viol_dt_irc_integral"] == pytest.approx((0.5 + 1e-4) * DT)
    assert kpis["viol_dt_irc_time_s"] == DT
    assert kpis["viol_tank_integral"] == kpis["viol_sump_integral"] == 0.0


def test_constraint_table_is_the_seeds():
    assert [(c.name, c.lower, c.upper) for c in PATH_CONSTRAINTS] == [
        ("impurity", 0.0, 1500.0), ("dt_irc", 2.0, 5.0), ("tank", 864_000.0, 3_456_000.0),
        ("sump", 5_000.0, 15_000.0),
    ]
    with pytest.raises(ValueError, match="valid"):
        path_constraint("purity")


def test_cost_energy_terminal_deviations_and_price_levels():
    tank = np.full(96, TERMINAL_TANK_MOL)
    tank[-1] += 17_280.0
    sump = np.full(96, SUMP0)
    sump[-1] = SUMP0 - 750.0
    price = np.tile([-20.0, 60.0], 48)
    kpis = _kpis(_trajectory(n_tank_mol=tank, sump_holdup_mol=sump, price=price))
    assert kpis["cost"] == pytest.approx(48 * (-20.0 + 60.0) * 0.3 * 0.25)  # MW · h per quarter hour
    assert kpis["energy_mwh"] == pytest.approx(0.3 * 24)
    assert kpis["terminal_dev_mol"] == pytest.approx(17_280.0)
    assert kpis["terminal_dev_pct"] == pytest.approx(1.0)
    assert kpis["terminal_sump_dev_mol"] == pytest.approx(-750.0)
    assert kpis["mean_price"] == pytest.approx(20.0)
    assert kpis["mean_abs_price"] == pytest.approx(40.0)
    assert kpis["solver_failures"] == 0


def test_adjusted_cost_is_the_cost_when_the_tank_ends_on_target():
    kpis = _kpis(_trajectory(price=np.linspace(-30.0, 200.0, 96)))
    assert kpis["terminal_dev_mol"] == 0.0
    assert kpis["adjusted_cost"] == kpis["cost"]  # exactly


def test_adjusted_cost_charges_a_shortfall_more_than_it_credits_a_surplus():
    price = np.linspace(20.0, 80.0, 96)  # mean 50 €/MWh
    short, long_ = np.full(96, TERMINAL_TANK_MOL), np.full(96, TERMINAL_TANK_MOL)
    short[-1] -= 10_000.0
    long_[-1] += 10_000.0
    # 10 000 mol · 37 kJ/mol = 370 MJ = 0.1027… MWh remade at 50 €/MWh: 5.1389 €; a surplus saves 16 kJ/mol,
    # 2.2222 €.
    charge, credit = 370e6 / 3.6e9 * 50.0, 160e6 / 3.6e9 * 50.0
    cost = float(np.sum(price * 0.3 * 0.25))
    shortfall = _kpis(_trajectory(price=price, n_tank_mol=short))
    surplus = _kpis(_trajectory(price=price, n_tank_mol=long_))
    assert shortfall["adjusted_cost"] == pytest.approx(cost + charge)
    assert surplus["adjusted_cost"] == pytest.approx(cost - credit)
    assert (charge, credit) == pytest.approx((5.138889, 2.222222), abs=1e-6)
    assert shortfall["inventory_value"] == pytest.approx(-charge)
    assert surplus["inventory_value"] == pytest.approx(credit)
    assert shortfall["inventory_price"] == pytest.approx(50.0)


def test_the_valuation_is_continuous_at_zero_and_convex_at_a_positive_price():
    for dev in (1e-6, 1.0, 1e3):
        up, down = inventory_value(dev, 0.0, RATES, 50.0), inventory_value(-dev, 0.0, RATES, 50.0)
        assert up == pytest.approx(dev * 16_000.0 * 50.0 / 3.6e9, rel=1e-12)
        assert down == pytest.approx(-dev * 37_000.0 * 50.0 / 3.6e9, rel=1e-12)
        assert -down > up > 0.0  # a mol short costs more than a mol over is worth
        sump_up, sump_down = inventory_value(0.0, dev, RATES, 50.0), inventory_value(0.0, -dev, RATES, 50.0)
        assert sump_up == pytest.approx(dev * 600.0 * 50.0 / 3.6e9)
        assert sump_down == pytest.approx(-dev * 2_200.0 * 50.0 / 3.6e9)
    assert inventory_value(0.0, 0.0, RATES, float("inf")) == 0.0
    assert abs(inventory_value(1e-9, -1e-9, RATES, 50.0)) < 1e-12  # nanomoles are worth nanocents
    devs = np.linspace(-5e4, 5e4, 101)
    charge = np.array([-inventory_value(d, 0.0, RATES, 50.0) for d in devs])
    assert np.all(np.diff(charge, 2) >= -1e-12)  # convex
    # The sump's valuation adds to the tank's; the price statistic is the day's mean or median.
    assert inventory_value(1e3, -1e3, RATES, 50.0) == pytest.approx(inventory_value(1e3, 0.0, RATES, 50.0)
                                                                    + inventory_value(0.0, -1e3, RATES, 50.0))
    spiky = np.array([10.0] * 95 + [1000.0])
    assert inventory_price(spiky, "mean") == pytest.approx(20.3125) and inventory_price(spiky, "median") == 10.0
    with pytest.raises(ValueError, match="unknown inventory price statistic 'max'"):
        inventory_price(spiky, "max")
    with pytest.raises(ValueError, match="tank_surplus_j_per_mol must be a finite energy"):
        InventoryRates(-1.0, 1.0, 1.0, 1.0)


def test_a_sump_left_low_is_charged_and_one_left_high_credited():
    sump = np.full(96, SUMP0)
    sump[-1] = SUMP0 - 1_000.0
    low = _kpis(_trajectory(sump_holdup_mol=sump, price=np.full(96, 90.0)))
    assert low["inventory_value"] == pytest.approx(-1_000.0 * 2_200.0 * 90.0 / 3.6e9)
    assert low["adjusted_cost"] == pytest.approx(low["cost"] - low["inventory_value"])


def test_solve_percentiles_ignore_plan_look_ups():
    solved = np.zeros(96, dtype=bool)
    solved[::4] = True
    solve_time = np.full(96, 50.0)  # look-ups made slow on purpose: they must not show in any percentile
    solve_time[::4] = np.arange(1.0, 25.0)
    kpis = _kpis(_trajectory(solved=solved, solve_time_s=solve_time))
    assert kpis["solve_p50_s"] == pytest.approx(12.5)  # median of 1..24
    assert kpis["solve_p95_s"] == pytest.approx(1.0 + 0.95 * 23)  # linear interpolation on 1..24
    assert kpis["solve_max_s"] == 24.0
    assert (kpis["n_solves"], kpis["n_lookups"]) == (24, 72)


def test_missing_solved_flags_count_as_solves_and_no_solve_gives_nan():
    times = np.linspace(0.001, 0.1, 96)
    old = _kpis(_trajectory(solved=np.full(96, np.nan)))
    assert (old["n_solves"], old["n_lookups"]) == (96, 0)
    assert old["solve_p50_s"] == pytest.approx(np.median(times))
    assert _kpis(_trajectory().drop(columns="solved"))["n_solves"] == 96
    none = _kpis(_trajectory(solved=np.zeros(96, dtype=bool)))
    assert np.isnan(none["solve_p50_s"]) and np.isnan(none["solve_max_s"]) and none["n_lookups"] == 96


def test_load_shifting_shows_as_negative_power_price_correlation():
    price = np.tile([10.0, 100.0], 48)
    assert power_price_correlation(_trajectory(price=price, p_net_w=400e3 - 1e3 * price)) == pytest.approx(-1.0)
    assert power_price_correlation(_trajectory(price=price)) == 0.0  # constant power


# --- KPIs relative to the day's references ----------------------------------------------------------------------


def _cells(rows: list[tuple]) -> pd.DataFrame:
    """(controller, day, seed, adjusted_cost[, status]) rows; every day's hash is its name, 20 MWh at 50 €/MWh."""
    out = []
    for controller, day, seed, adj, *status in rows:
        out.append({"controller": controller, "scenario": day, "scenario_hash": day, "seed": seed,
                    "status": status[0] if status else "ok", "cost": adj, "adjusted_cost": adj,
                    "energy_mwh": 20.0, "mean_abs_price": 50.0})
    return pd.DataFrame(out)


def _refs(**days: tuple[float, float, float]) -> pd.DataFrame:
    """day=(reference_cost, nominal_cost, bound_cost), all with 20 MWh of reference energy."""
    return pd.DataFrame(
        [{"scenario_hash": d, "reference_cost": r, "nominal_cost": n, "bound_cost": b, "reference_energy_mwh": 20.0,
          "reference_electricity_cost": r} for d, (r, n, b) in days.items()]
    ).set_index("scenario_hash")


def _by(table: pd.DataFrame, column: str) -> dict[tuple[str, str], float]:
    return {(r.controller, r.scenario): getattr(r, column) for r in table.itertuples()}


def test_savings_capture_and_gap_against_the_days_references():
    # Money at stake: 20 MWh · 50 €/MWh = 1000 €. Reference 1000 €, nominal 1100 €, bound 800 €.
    table = derive_relative_kpis(
        _cells([("steady_state", "a", 0, 1000.0), ("enmpc", "a", 0, 800.0), ("lmpc", "a", 0, 900.0),
                ("sbm", "a", 0, 950.0, "failed")]),
        _refs(a=(1000.0, 1100.0, 800.0)),
    )
    savings, capture, gap = _by(table, "savings_pct"), _by(table, "capture_pct"), _by(table, "gap_pct")
    assert savings[("lmpc", "a")] == pytest.approx(10.0)
    assert _by(table, "savings_vs_nominal_pct")[("lmpc", "a")] == pytest.approx(20.0)
    assert capture[("steady_state", "a")] == 0.0 and capture[("enmpc", "a")] == 100.0  # exactly
    assert gap[("steady_state", "a")] == 100.0 and gap[("enmpc", "a")] == 0.0
    assert capture[("lmpc", "a")] == pytest.approx(50.0) and gap[("lmpc", "a")] == pytest.approx(50.0)
    assert _by(table, "opportunity")[("lmpc", "a")] == pytest.approx(200.0)
    assert not table["no_opportunity"].iloc[:3].any()
    failed = table[table["status"] == "failed"].iloc[0]
    assert np.isnan([failed.savings_pct, failed.capture_pct, failed.gap_pct, failed.opportunity]).all()
    assert pd.isna(failed.no_opportunity)
    assert (table["reference_cost"] == 1000.0).all() and (table["bound_cost"] == 800.0).all()


def test_savings_equal_the_usual_percentage_on_a_positive_price_day_at_constant_reference_power():
    price = 40.0 + 30.0 * np.sin(np.linspace(0.0, 2.0 * np.pi, 96))  # positive prices
    reference = _kpis(_trajectory(price=price))
    shifted = _kpis(_trajectory(price=price, p_net_w=300e3 - 1e3 * (price - price.mean())))
    cells = pd.DataFrame([{"controller": "x", "scenario": "d", "scenario_hash": "h", "seed": 0, "status": "ok",
                           **shifted}])
    refs = pd.DataFrame({"reference_cost": [reference["adjusted_cost"]],
                         "reference_energy_mwh": [reference["energy_mwh"]]}, index=["h"])
    derived = derive_relative_kpis(cells, refs).iloc[0]
    usual = 100.0 * (reference["cost"] - shifted["cost"]) / reference["cost"]
    assert usual > 1.0  # the shift does save
    assert derived.savings_pct == pytest.approx(usual)
    assert np.isnan(derived.capture_pct) and pd.isna(derived.no_opportunity)  # no bound computed


def test_savings_on_a_negative_or_zero_cost_day_are_finite_and_bounded():
    # Reference cost −2 € (mostly negative prices), 20 MWh at a mean |price| of 50 €/MWh: 1000 € at stake.
    table = derive_relative_kpis(_cells([("x", "neg", 0, -10.0), ("x", "zero", 0, -5.0)]),
                                 _refs(neg=(-2.0, np.nan, np.nan), zero=(0.0, np.nan, np.nan)))
    savings = _by(table, "savings_pct")
    assert savings[("x", "neg")] == pytest.approx(100.0 * 8.0 / 1000.0)  # not 400 % of |−2 €|
    assert savings[("x", "zero")] == pytest.approx(100.0 * 5.0 / 1000.0)  # a zero reference cost is no problem
    assert np.isnan(_by(table, "savings_vs_nominal_pct")[("x", "neg")])  # nominal not computed


def test_days_without_opportunity_get_no_capture_and_are_counted():
    # Threshold max(1 €, 0.5 % · 1000 €) = 5 €: a bound saving 3 € is no opportunity, 6 € is.
    cells = _cells([("lmpc", "flat", 0, 999.0), ("lmpc", "some", 0, 997.0), ("lmpc", "nobound", 0, 990.0)])
    table = derive_relative_kpis(cells, _refs(flat=(1000.0, np.nan, 997.0), some=(1000.0, np.nan, 994.0),
                                              nobound=(1000.0, np.nan, np.nan)))
    capture = _by(table, "capture_pct")
    assert np.isnan(capture[("lmpc", "flat")]) and np.isnan(_by(table, "gap_pct")[("lmpc", "flat")])
    assert capture[("lmpc", "some")] == pytest.approx(50.0)
    assert np.isnan(capture[("lmpc", "nobound")])
    flags = _by(table, "no_opportunity")
    assert flags[("lmpc", "flat")] and not flags[("lmpc", "some")]  # bool(<NA>) would raise
    assert pd.isna(flags[("lmpc", "nobound")])
    row = aggregate(table).set_index("controller").loc["lmpc"]
    assert (row["days"], row["days_with_opportunity"], row["no_opportunity_days"]) == (3, 1, 1)
    assert row["capture_pct_n_days"] == 1


def test_the_absolute_opportunity_floor_applies_on_a_small_day():
    # 1 MWh at 50 €/MWh: 0.5 % is 0.25 €, so the 1 € floor decides.
    cells = _cells([("x", "tiny", 0, 10.0), ("x", "small", 0, 10.0)]).assign(mean_abs_price=50.0)
    refs = _refs(tiny=(10.0, np.nan, 9.2), small=(10.0, np.nan, 8.5)).assign(reference_energy_mwh=1.0)
    flags = _by(derive_relative_kpis(cells, refs), "no_opportunity")
    assert flags[("x", "tiny")] and not flags[("x", "small")]


def test_beating_the_bound_flags_the_whole_day_and_derived_columns_are_recomputed():
    cells = _cells([("enmpc", "a", 0, 800.0), ("lmpc", "a", 0, 800.0 - 1e-4), ("sbm", "a", 0, 900.0, "failed"),
                    ("enmpc", "b", 0, 800.0), ("lmpc", "b", 0, 799.0), ("sbm", "b", 0, 900.0)])
    cells["savings_pct"] = 999.0  # frozen by an old store: must not survive
    cells["suspicious"] = True
    table = derive_relative_kpis(cells, _refs(a=(1000.0, np.nan, 800.0), b=(1000.0, np.nan, 800.0)))
    assert table.groupby("scenario")["suspicious"].all().to_dict() == {"a": False, "b": True}
    assert table.groupby("scenario")["suspicious"].any().to_dict() == {"a": False, "b": True}
    assert _by(table, "savings_pct")[("sbm", "b")] == pytest.approx(10.0)
    # The bound's own cell equals its cost and does not flag; any other cell below it does, an eNMPC with other
    # options as well (the bound optimises the score, so nothing should beat it).
    own = derive_relative_kpis(_cells([("enmpc", "c", 0, 800.0)]), _refs(c=(1000.0, np.nan, 800.0)))
    assert not own["suspicious"].any()
    variant = derive_relative_kpis(_cells([("enmpc", "c", 0, 790.0)]), _refs(c=(1000.0, np.nan, 800.0)))
    assert variant["suspicious"].all()


# --- statistics across days and seeds ----------------------------------------------------------------------------


def _kpi_table(values: dict[str, dict[str, list[float]]]) -> pd.DataFrame:
    """controller -> day -> seed values of adjusted_cost, with a reference of 1000 € and 1000 € at stake."""
    rows = [(c, day, s, v) for c, days in values.items() for day, vs in days.items() for s, v in enumerate(vs)]
    days = {day for d in values.values() for day in d}
    return derive_relative_kpis(_cells(rows), _refs(**{d: (1000.0, np.nan, 800.0) for d in days}))


def test_iqm_ignores_the_tails():
    assert iqm([0, 1, 2, 3, 4, 5, 6, 1000]) == pytest.approx(3.5)


def test_the_iqm_is_scipys_trimmed_mean_to_the_bit():
    import scipy.stats

    from benchmark.statistics import _iqm_along

    rng = np.random.default_rng(0)
    for n in range(1, 40):
        values = rng.normal(0.0, 10.0 ** rng.uniform(-3, 4), (257, n))
        values[::3] = np.round(values[::3], 1)  # ties
        assert _iqm_along(values).tobytes() == scipy.stats.trim_mean(values, 0.25, axis=-1).tobytes()
        assert iqm(values[0]) == float(scipy.stats.trim_mean(values[0], 0.25))


def test_iqm_interval_brackets_the_iqm_and_degenerates_honestly():
    # sorted −50, 1, 2, 2.5, 3, 3.5, 4, 100: the middle half is 2, 2.5, 3, 3.5
    point, lo, hi = iqm_interval([1.0, 2.0, 3.0, 4.0, 100.0, -50.0, 2.5, 3.5])
    assert point == pytest.approx(2.75) and -50.0 <= lo <= point <= hi <= 100.0
    assert iqm_interval([4000.0])[0] == 4000.0 and np.isnan(iqm_interval([4000.0])[1])
    assert iqm_interval([5.0, 5.0, 5.0]) == (5.0, 5.0, 5.0)


def test_who_paid_splits_every_saving_into_electricity_and_inventory():
    """A cell that spends 10 € more on electricity and leaves product valued at 30 €: saving 20 € = −10 + 30."""
    cells = _cells([("filler", "d", 0, 980.0), ("steady_state", "d", 0, 1000.0)])
    cells.loc[0, "cost"] = 1010.0
    table = derive_relative_kpis(cells, _refs(d=(1000.0, np.nan, 900.0)))
    filler = table[table["controller"] == "filler"].iloc[0]
    assert filler["electricity_saving"] == pytest.approx(-10.0)
    row = aggregate(table, kpis=("capture_pct",)).set_index("controller").loc["filler"]
    # 1000 € at stake (20 MWh at 50 €/MWh): 2 % saved, −1 % of it electricity, 3 % inventory.
    assert (row["pooled_savings_pct"], row["pooled_electricity_pct"], row["pooled_inventory_pct"]) == pytest.approx(
        (2.0, -1.0, 3.0))


def test_aggregate_uses_per_day_seed_means():
    # Day savings 0, 10, 20, 30 %; "many" has five identical seeds on the first day, "one" has one seed a day.
    one = {f"d{i}": [1000.0 - 100.0 * i] for i in range(4)}
    many = {**one, "d0": [1000.0] * 5}
    agg = aggregate(_kpi_table({"one": one, "many": many})).set_index("controller")
    # IQM of the per-day means (0, 10, 20, 30): the middle two, 15 %. Pooling the 8 cells would give 2.5 %.
    assert agg.loc["one", "savings_pct_iqm"] == pytest.approx(15.0)
    assert agg.loc["many", "savings_pct_iqm"] == pytest.approx(15.0)
    assert agg.loc["many", "savings_pct_median"] == pytest.approx(15.0)
    assert (agg.loc["many", "days"], agg.loc["many", "cells"]) == (4, 8)
    # Pooled: Σ saved / Σ at stake = (0 + 100 + 200 + 300) / 4000.
    assert agg.loc["many", "pooled_savings_pct"] == pytest.approx(15.0)


def test_pooled_savings_weigh_days_by_the_money_at_stake():
    table = _kpi_table({"x": {"big": [900.0], "small": [990.0, 970.0]}})
    table.loc[table["scenario"] == "small", "reference_energy_mwh"] = 2.0  # 100 € at stake instead of 1000 €
    row = aggregate(table).set_index("controller").loc["x"]
    # Saved 100 € of 1000 € and, on average over seeds, 20 € of 100 €.
    assert row["pooled_savings_pct"] == pytest.approx(100.0 * (100.0 + 20.0) / (1000.0 + 100.0))


def test_confidence_intervals_need_ten_days():
    rng = np.random.default_rng(3)
    few = {f"d{i}": list(1000.0 - rng.uniform(0, 200, size=3)) for i in range(MIN_DAYS_FOR_CI - 1)}
    enough = {**few, "extra": [900.0, 950.0, 920.0]}
    agg = aggregate(_kpi_table({"few": few, "enough": enough})).set_index("controller")
    assert np.isnan(agg.loc["few", ["savings_pct_ci_low", "savings_pct_ci_high"]].astype(float)).all()
    assert agg.loc["few", "savings_pct_ci_note"] == "n < 10"
    assert np.isfinite(agg.loc["few", "savings_pct_iqm"])  # the point estimate is still reported
    low, high = agg.loc["enough", "savings_pct_ci_low"], agg.loc["enough", "savings_pct_ci_high"]
    assert low < agg.loc["enough", "savings_pct_iqm"] < high
    assert agg.loc["enough", "savings_pct_ci_note"] == ""
    # Capture is defined on these days too, so its CI follows the same rule.
    assert np.isfinite(agg.loc["enough", "capture_pct_ci_low"]) and np.isnan(agg.loc["few", "capture_pct_ci_low"])


def test_bootstrap_resamples_days_not_cells():
    # 12 days far apart, 5 seeds a day within ±0.01 of the day's value: the evidence is 12 days, not 60 cells.
    rng = np.random.default_rng(7)
    day_values = rng.normal(0.0, 10.0, size=12)
    by_day = {d: v + rng.uniform(-0.01, 0.01, size=5) for d, v in enumerate(day_values)}
    low, high = bootstrap_ci(by_day, n_resamples=4000)
    # Independent reference: percentile bootstrap of the IQM over the 12 day means.
    means = np.array([v.mean() for v in by_day.values()])
    ref = scipy.stats.bootstrap((means,), lambda x, axis: scipy.stats.trim_mean(x, 0.25, axis=axis),
                                n_resamples=4000, method="percentile", random_state=np.random.default_rng(0))
    ref_width = ref.confidence_interval.high - ref.confidence_interval.low
    assert (high - low) == pytest.approx(ref_width, rel=0.2)
    # Resampling the 60 cells as if independent would give an interval about sqrt(5) times narrower.
    cells = scipy.stats.bootstrap((np.concatenate(list(by_day.values())),),
                                  lambda x, axis: scipy.stats.trim_mean(x, 0.25, axis=axis), n_resamples=4000,
                                  method="percentile", random_state=np.random.default_rng(0))
    assert cells.confidence_interval.high - cells.confidence_interval.low < 0.6 * ref_width  # the test can tell


def test_bootstrap_resamples_seeds_within_each_day():
    # Every day's seeds are 0 and 10: all day means are 5, yet a re-draw of the seeds can move them.
    by_day = {d: [0.0, 10.0] for d in range(12)}
    low, high = bootstrap_ci(by_day)
    assert 0.0 <= low < 5.0 < high <= 10.0
    assert bootstrap_ci(by_day) == (low, high)  # reproducible
    assert bootstrap_ci({d: [3.0, 3.0] for d in range(12)}) == (3.0, 3.0)
    assert np.isnan(bootstrap_ci({d: [float(d)] for d in range(MIN_DAYS_FOR_CI - 1)})).all()
