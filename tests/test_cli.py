"""The command line as a user meets it: output contracts and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from benchmark.cli import main
from benchmark.scenarios import get_set, list_sets
from benchmark.store import Store


def test_plant_json_has_the_stable_names(capsys):
    assert main(["plant", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"nominal", "economic", "corners"} and len(data["corners"]) == 8
    economic, nominal = data["economic"], data["nominal"]
    assert set(economic["inputs"]) == set(nominal["inputs"]) and set(economic["outputs"]) == set(nominal["outputs"])
    # The nominal point of the specification (docs/plant.md §4.9, §4.10): its inputs, the [CALC] P_top / T_top of
    # the design prototype, and its production (1 - xi_tur)(1 - xi_top) n_MAC = 0.95 * 0.48 * 40 = 18.24 mol/s.
    assert [nominal["inputs"][k] for k in ("n_mac_mol_s", "xi_tur", "xi_top")] == [40.0, 0.05, 0.52]
    assert nominal["outputs"]["p_top_bar"] == pytest.approx(7.91, abs=0.05)
    assert nominal["outputs"]["t_top_k"] == pytest.approx(100.19, abs=0.05)
    assert nominal["outputs"]["product_mol_s"] == pytest.approx(18.24, rel=1e-12)
    for point in (nominal, economic):
        out = point["outputs"]
        assert out["p_net_w"] == pytest.approx(out["p_comp_w"] + out["p_liq_w"] - out["p_tur_w"], rel=1e-12)
    # The economic point: the nominal production at least 5 % cheaper (docs/plant.md §4.9), inside every path bound,
    # with its sump on the upper back-off: 15 000 mol less 5 % of the 10 000-mol sump band (docs/plant.md §2).
    assert economic["outputs"]["product_mol_s"] == pytest.approx(18.24, abs=1e-6)
    assert economic["outputs"]["p_net_w"] < 0.95 * nominal["outputs"]["p_net_w"]
    assert economic["outputs"]["impurity_ppm"] <= 1500.0 and 2.0 <= economic["outputs"]["dt_irc_k"] <= 5.0
    assert economic["sump_holdup_mol"] == pytest.approx(15_000.0 - 0.05 * 10_000.0, abs=1.0)


def test_list_scenarios_shows_every_set_with_its_size_and_dates(capsys):
    assert main(["list", "scenarios"]) == 0
    # A wide frame printed in two blocks: name, description, size, market; then currency, dates and statistics.
    first, second = capsys.readouterr().out.split("\n\n")[:2]
    rows, stats = first.splitlines()[1:], second.splitlines()[1:]
    names = [row.split()[0] for row in rows]
    assert names == list_sets() and len(stats) == len(rows)
    size = {name: int(row.split()[-2]) for name, row in zip(names, rows, strict=True)}
    dates = {name: tuple(row.split()[1:3]) for name, row in zip(names, stats, strict=True)}
    # Sizes by hand: 4 day types x 4 markets, the three epex3 regimes, 12 test months; the documented epex_da split
    # (benchmark/scenarios: training 2023, test 2024, a leap year) gives 365 and 366 complete days.
    assert (size["default"], size["mixed:volatile"], size["epex3"], size["monthly"]) == (16, 4, 3, 12)
    assert (size["train"], dates["train"]) == (365, ("2023-01-01", "2023-12-31"))
    assert (size["test"], dates["test"]) == (366, ("2024-01-01", "2024-12-31"))
    assert size["epex_da:test"] == size["test"] and dates["epex_da:test"] == dates["test"]


def test_unknown_controller_is_one_clear_line(capsys, tmp_path):
    assert main(["run", "--controller", "magic", "--store", str(tmp_path / "s.db")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown controller 'magic'; valid names:") and "enmpc" in err
    assert len(err.splitlines()) == 1


def test_run_needs_a_controller_choice(capsys, tmp_path):
    assert main(["run", "--store", str(tmp_path / "s.db")]) == 2
    assert "--all" in capsys.readouterr().err


def test_malformed_price_file_names_file_and_line(capsys, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("timestamp,price\n2024-01-01T00:00,10\n2024-01-01T01:00,nan\n")
    assert main(["run", "--controller", "steady_state", "--prices", str(bad), "--store", str(tmp_path / "s.db")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "line 3" in err


def test_run_prints_its_id_last_and_show_export_work(capsys, tmp_path):
    store = str(tmp_path / "s.db")
    assert main(["run", "--controller", "steady_state", "--scenarios", "epex3", "--executor", "inline", "--no-bound",
                 "--store", store, "--run-id", "mine"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == "run: mine"
    # One line per phase that ran, its seconds and share; then the worker's (here: this process's) peak memory.
    phases = [line.split(":")[0].removeprefix("phase ") for line in out if line.startswith("phase ")]
    assert phases == ["reference", "nominal"]  # the steady state plays no cell of its own: it is the reference
    memory = next(line for line in out if line.startswith("peak worker memory: "))
    assert 0.01 < float(memory.split()[-2]) < 24
    # The manifest names what the numbers depend on beyond the code: the CPU, its vector units, torch's kernels.
    machine = Store(store, read_only=True).manifest("mine")["machine"]
    assert machine["cpu_model"] and machine["cpus"] >= 1 and isinstance(machine["simd"], list)
    assert machine["torch_cpu_capability"] in {"DEFAULT", "NO AVX", "AVX2", "AVX512", "ZVECTOR", "VSX"}
    assert main(["show", "mine", "--store", store]) == 0
    shown = capsys.readouterr().out
    assert all(day.name in shown for day in get_set("epex3"))  # one row per day of the set
    assert main(["export", "mine", "--parquet", str(tmp_path / "out"), "--store", store]) == 0
    kpis = pd.read_parquet(tmp_path / "out" / "kpis.parquet")
    assert sorted(kpis["scenario"]) == sorted(day.name for day in get_set("epex3"))
    # The steady state is its own reference: it saves exactly nothing and ends on the terminal target.
    assert (kpis["savings_pct"] == 0.0).all() and np.allclose(kpis["terminal_dev_mol"], 0.0, atol=1e-3)
    assert main(["show", "nope", "--store", store]) == 2
    assert "stored runs: mine" in capsys.readouterr().err


def test_a_price_file_with_unused_days_gets_one_plain_note_not_a_python_warning(tmp_path, capsys):
    from datetime import datetime, timedelta

    start = datetime(2024, 3, 4, 6)  # the first day is partial
    rows = [f"{(start + timedelta(hours=k)).isoformat()},{50 + k % 7}" for k in range(18 + 48)]
    (tmp_path / "prices.csv").write_text("\n".join(["timestamp,price", *rows]) + "\n")
    (tmp_path / "e.toml").write_text(f'name = "pf"\nscenarios = ["{tmp_path / "prices.csv"}"]\nseeds = [0, 1]\n'
                                     "[controllers.steady_state]\n")
    assert main(["run", "--experiment", str(tmp_path / "e.toml"), "--dry-run", "--store", str(tmp_path / "s.db")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"note: {tmp_path / 'prices.csv'}: 2 complete day(s) used; not used: 2024-03-04 (partial, first "
                   "value at 06:00)"]
