"""The scorer: KPIs from trajectories and statistics across days and seeds."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, path_constraint
from benchmark.metrics import (
    add_gaps,
    aggregate,
    bootstrap_ci,
    cell_kpis,
    iqm,
    power_price_correlation,
    savings_pct,
    violation_kpis,
)

DT = 900.0


def _trajectory(n: int = 96, **overrides) -> pd.DataFrame:
    base = {
        "price": np.full(n, 50.0),
        "p_net_w": np.full(n, 300e3),
        "impurity_ppm": np.full(n, 600.0),
        "dt_irc_k": np.full(n, 3.3),
        "n_tank_mol": np.full(n, TERMINAL_TANK_MOL),
        "sump_holdup_mol": np.full(n, 1e4),
        "solve_time_s": np.linspace(0.001, 0.1, n),
        "solver_failed": np.zeros(n, dtype=bool),
    }
    base.update(overrides)
    frame = pd.DataFrame(base)
    frame["step_cost"] = frame["price"] * frame["p_net_w"] * DT / 3.6e9
    return frame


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


def test_cost_savings_energy_and_terminal_deviation():
    tank = np.full(96, TERMINAL_TANK_MOL)
    tank[-1] += 17_280.0
    kpis = cell_kpis(_trajectory(n_tank_mol=tank), DT, reference_cost=400.0)
    assert kpis["cost"] == pytest.approx(96 * 50.0 * 0.3 * 0.25)
    assert kpis["energy_mwh"] == pytest.approx(0.3 * 24)
    assert kpis["savings_pct"] == pytest.approx(100 * (400 - 360) / 400)
    assert kpis["terminal_dev_mol"] == pytest.approx(17_280.0)
    assert kpis["terminal_dev_pct"] == pytest.approx(1.0)
    assert kpis["solve_p50_s"] == pytest.approx(np.median(np.linspace(0.001, 0.1, 96)))
    assert kpis["solver_failures"] == 0


def test_savings_on_a_negative_price_day_keep_their_sign():
    assert savings_pct(-120.0, -100.0) == pytest.approx(20.0)  # earning more is a saving
    assert savings_pct(-80.0, -100.0) == pytest.approx(-20.0)


def test_load_shifting_shows_as_negative_power_price_correlation():
    price = np.tile([10.0, 100.0], 48)
    assert power_price_correlation(_trajectory(price=price, p_net_w=400e3 - 1e3 * price)) == pytest.approx(-1.0)
    assert power_price_correlation(_trajectory(price=price)) == 0.0  # constant power


def _table(costs: dict[tuple[str, str], float]) -> pd.DataFrame:
    rows = [{"controller": c, "scenario": s, "seed": 0, "status": "ok", "cost": v, "savings_pct": 0.0}
            for (c, s), v in costs.items()]
    return pd.DataFrame(rows)


def test_gap_is_to_enmpc_and_beating_it_flags_the_day():
    table = add_gaps(_table({("enmpc", "a"): 100.0, ("lmpc", "a"): 110.0, ("enmpc", "b"): 50.0,
                             ("lmpc", "b"): 45.0, ("lmpc", "c"): 80.0, ("sbm", "c"): 90.0}))
    gap = {(r.controller, r.scenario): r.gap_pct for r in table.itertuples()}
    assert gap[("lmpc", "a")] == pytest.approx(10.0)
    assert gap[("enmpc", "a")] == 0.0
    assert gap[("lmpc", "b")] == pytest.approx(-10.0)
    assert gap[("sbm", "c")] == pytest.approx(12.5)  # no eNMPC: best known cost
    flagged = table.groupby("scenario")["suspicious"].all()
    assert flagged.to_dict() == {"a": False, "b": True, "c": False}


def test_iqm_ignores_the_tails():
    assert iqm([0, 1, 2, 3, 4, 5, 6, 1000]) == pytest.approx(3.5)


def test_bootstrap_ci_covers_the_iqm_and_is_reproducible():
    rng = np.random.default_rng(1)
    by_day = {d: rng.normal(d, 1.0, size=5) for d in range(8)}
    low, high = bootstrap_ci(by_day)
    pooled = np.concatenate(list(by_day.values()))
    assert low < iqm(pooled) < high
    assert (low, high) == bootstrap_ci(by_day)
    assert bootstrap_ci({"a": [3.0]}) == (3.0, 3.0)
    narrow = bootstrap_ci({d: [float(d)] for d in range(8)})
    assert narrow[0] < 3.5 < narrow[1]  # days vary even when seeds do not


def test_aggregate_reports_median_iqm_and_ci_per_controller():
    table = add_gaps(_table({("enmpc", s): 100.0 + i for i, s in enumerate("abcdef")}
                            | {("lmpc", s): 110.0 + 2 * i for i, s in enumerate("abcdef")}))
    agg = aggregate(table).set_index("controller")
    assert agg.loc["lmpc", "days"] == 6
    assert agg.loc["enmpc", "gap_pct_median"] == 0.0
    assert agg.loc["lmpc", "cost_ci_low"] <= agg.loc["lmpc", "cost_iqm"] <= agg.loc["lmpc", "cost_ci_high"]
