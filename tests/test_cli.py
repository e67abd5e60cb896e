"""The command line as a user meets it: output contracts and one-line errors."""

from __future__ import annotations

import json

import pytest

from benchmark.cli import main


def test_plant_json_has_the_stable_names(capsys):
    assert main(["plant", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"nominal", "economic", "corners"} and len(data["corners"]) == 8
    assert data["nominal"]["outputs"]["p_top_bar"] == pytest.approx(7.91, abs=0.05)
    economic, nominal = data["economic"], data["nominal"]
    assert set(economic["inputs"]) == set(nominal["inputs"]) and set(economic["outputs"]) == set(nominal["outputs"])
    # Cheaper than nominal at the same production, inside every path bound, its sump holdup stated.
    assert economic["outputs"]["p_net_w"] < nominal["outputs"]["p_net_w"]
    assert economic["outputs"]["product_mol_s"] == pytest.approx(nominal["outputs"]["product_mol_s"], abs=1e-6)
    assert economic["outputs"]["impurity_ppm"] <= 1500.0 and 2.0 <= economic["outputs"]["dt_irc_k"] <= 5.0
    assert 5_000.0 <= economic["sump_holdup_mol"] <= 15_000.0


def test_list_scenarios_shows_sets_with_statistics(capsys):
    assert main(["list", "scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("train", "test", "volatile", "negative", "default", "ercot_rtm:test"):
        assert name in out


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
    assert main(["run", "--controller", "steady_state", "--scenarios", "epex3", "--jobs", "1", "--no-bound",
                 "--store", store, "--run-id", "mine"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "run: mine"
    assert main(["show", "mine", "--store", store]) == 0
    assert "epex_da/2024-12-12" in capsys.readouterr().out
    assert main(["export", "mine", "--parquet", str(tmp_path / "out"), "--store", store]) == 0
    assert (tmp_path / "out" / "kpis.parquet").exists()
    assert main(["show", "nope", "--store", store]) == 2
    assert "stored runs: mine" in capsys.readouterr().err
