"""The generated report: notebook built, executed headless and exported; figures and tables from the store."""

from __future__ import annotations

import re
import sys

import nbformat
import numpy as np
import pandas as pd
import pytest

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.controller import register_controller
from benchmark.experiment import ControllerSpec, Experiment
from benchmark.metrics import add_gaps, iqm
from benchmark.runner import run_experiment
from benchmark.scenarios import get_set
from benchmark.store import Store
from benchmark.tables import kpi_table
from reports import figures
from reports.build import build_report, make_notebook

register_controller("shifter", "fixture_controllers:OverProducer")
register_controller("blowup", "fixture_controllers:Raiser")  # fails at step 3

FIGURES = ("learning_curves", "day_power", "day_constraints", "compute")


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Store:
    """Run 'full': steady state, an over-producer and a controller that fails at step 3 on the 3 default days,
    plus direct_rl curves for 3 seeds. Run 'bare': the steady state alone, no curves."""
    store = Store(tmp_path_factory.mktemp("report") / "s.db")
    specs = (ControllerSpec("steady_state"), ControllerSpec("shifter"), ControllerSpec("blowup"))
    full = Experiment("full", specs, scenarios=("default",))
    assert run_experiment(full, store, "full", jobs=1, progress=False).failed == 3
    rng = np.random.default_rng(0)
    for seed in range(3):
        steps = np.arange(0, 5001, 500)
        curve = pd.DataFrame(
            {
                "timesteps": steps,
                "eval_return": -200.0
                + 150.0 * (1.0 - np.exp(-steps / 1500.0))
                + rng.normal(0.0, 5.0, steps.size),
                "wall_time_s": 2.0 * (1.0 + steps / 500.0),
            }
        )
        store.write_learning_curve("full", "direct_rl", seed, curve)
    bare = Experiment("bare", (ControllerSpec("steady_state"),), scenarios=("default",))
    run_experiment(bare, store, "bare", jobs=1, progress=False)
    return store


def _text(html: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", re.sub(r"<style.*?</style>", "", html, flags=re.S)))


def _assert_clean(out_dir) -> None:
    nb = nbformat.read(out_dir / "report.ipynb", as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.execution_count for c in code)  # every cell ran
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert not [o for o in outputs if o.output_type == "stream" and o.name == "stderr"]
    assert nb.metadata.kernelspec.name == "python3" and nb.metadata.language_info.name == "python"


def test_report_of_a_run_with_curves_has_every_figure_and_the_kpi_table(store, tmp_path):
    html_path = build_report(store.path, "full", out_dir=tmp_path / "out")
    assert html_path == tmp_path / "out" / "report.html"
    html = html_path.read_text()
    _assert_clean(tmp_path / "out")
    assert "Traceback" not in html and "ename" not in html
    images = re.findall(r'<img[^>]+src="data:image/png;base64,([A-Za-z0-9+/=]{1000,})"', html)
    assert len(images) == len(FIGURES)
    for name in FIGURES:
        png = (tmp_path / "out" / f"fig_{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG")
    text = _text(html)
    assert "KPIs per controller" in text and "Savings vs steady state [%] per day" in text
    for controller in ("steady_state", "shifter"):
        assert controller in text
    assert "No RL learning curves" not in text
    # The header names the run's cells, and the kernel ran this interpreter.
    assert "cells: 9 (6 ok, 3 failed) on 3 days" in text
    assert "Failed cells (3)" in text and "controller blew up on purpose" in text
    assert sys.executable in text
    # Default day: the most volatile of the run (largest price spread), computed here from the scenarios.
    volatile = max(get_set("default"), key=lambda s: float(np.ptp(s.prices)))
    assert f"Day {volatile.name} " in text


def test_report_of_a_bare_run_says_what_is_missing(store, tmp_path):
    html = build_report(store.path, "bare", out_dir=tmp_path / "bare").read_text()
    _assert_clean(tmp_path / "bare")
    text = _text(html)
    assert "No RL learning curves in this run: run python -m benchmark train" in text
    assert "No RL training records in this run" in text
    assert "No eNMPC cells in this run" in text
    assert "KPIs per controller" in text
    assert not (tmp_path / "bare" / "fig_learning_curves.png").exists()
    assert (tmp_path / "bare" / "fig_day_power.png").exists()


def test_bad_arguments_fail_before_anything_runs(store, tmp_path):
    with pytest.raises(ValueError, match=r"not a scenario of this run; the run's scenarios: epex_da/"):
        build_report(store.path, "full", out_dir=tmp_path / "x", day="1999-01-01")
    with pytest.raises(KeyError, match="stored runs: "):
        build_report(store.path, "no_such_run", out_dir=tmp_path / "x")
    with pytest.raises(FileNotFoundError, match="no result store"):
        build_report(tmp_path / "missing.db", "full", out_dir=tmp_path / "x")
    assert not (tmp_path / "x" / "report.html").exists()


def test_notebook_is_parameterised_and_thin(tmp_path):
    nb = make_notebook(tmp_path / "s.db", "r1", "epex_da/2024-07-07", tmp_path)
    params = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert (
        len(params) == 1
        and "RUN_ID = 'r1'" in params[0].source
        and "DAY = 'epex_da/2024-07-07'" in params[0].source
    )
    assert nb.metadata.kernelspec.language == "python"
    code = [c.source for c in nb.cells if c.cell_type == "code"]
    assert all(len(src.splitlines()) <= 6 for src in code)  # logic lives in reports/figures.py


# --------------------------------------------------------------------------------------------- pure pieces


def test_day_choice_takes_the_largest_spread_and_accepts_a_date():
    traj = pd.DataFrame(
        {
            "scenario": ["m/2024-01-01"] * 3 + ["m/2024-01-02"] * 3,
            "price": [10.0, 50.0, 20.0, -30.0, 40.0, 0.0],
        }
    )
    assert figures.default_day(traj) == "m/2024-01-02"
    assert figures.resolve_day(traj["scenario"], None, traj) == "m/2024-01-02"
    assert figures.resolve_day(traj["scenario"], "2024-01-01") == "m/2024-01-01"
    with pytest.raises(ValueError, match="m/2024-01-01, m/2024-01-02"):
        figures.resolve_day(traj["scenario"], "2024-02-01")


def test_iqm_band_matches_the_suite_iqm_and_covers_it():
    values = [1.0, 2.0, 3.0, 4.0, 100.0]
    centre, low, high = figures.iqm_with_ci(values)
    assert centre == pytest.approx(iqm(values))
    assert low <= centre <= high
    assert np.isnan(figures.iqm_with_ci([3.0])[1])


def test_learning_curve_reference_line_only_when_comparable():
    curves = pd.DataFrame(
        {
            "controller": "direct_rl",
            "seed": np.repeat([0, 1], 3),
            "timesteps": np.tile([0, 100, 200], 2),
            "eval_return": [-9.0, -5, -3, -8, -6, -2],
        }
    )
    fig, notes = figures.learning_curve_figure(curves)
    assert not [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert "no eNMPC return reference" in notes[0]
    fig, notes = figures.learning_curve_figure(curves.assign(enmpc_return=-1.0))
    dashed = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 1 and dashed[0].get_ydata()[0] == -1.0
    band = figures.curve_band(curves)
    assert band["seeds"].tolist() == [2, 2, 2] and band["iqm"].tolist() == [-8.5, -5.5, -2.5]


def test_constraint_figure_draws_every_bound(store):
    traj = store.trajectories("full")
    fig = figures.day_constraints_figure(traj, traj["scenario"].iloc[0])
    dashed = {
        round(float(ln.get_ydata()[0]), 6)
        for ax in fig.axes
        for ln in ax.get_lines()
        if ln.get_linestyle() == "--"
    }
    for c in PATH_CONSTRAINTS:
        scale = 1e-6 if c.output == "n_tank_mol" else 1.0
        assert {round(c.lower * scale, 6), round(c.upper * scale, 6)} <= dashed
    # The over-producer fills the tank, and the tank's bounds are visible on its panel.
    tank_ax = fig.axes[0]
    low, high = tank_ax.get_ylim()
    assert low < 0.864 and high > 3.456


def test_kpi_summary_counts_days_a_controller_beat_enmpc(store):
    table = kpi_table(store, "full")
    # Call the over-producer "enmpc": the steady state is then cheaper than the bound on every day.
    table = add_gaps(table.assign(controller=table["controller"].replace({"shifter": "enmpc"})))
    summary = figures.kpi_summary(table, "EUR")
    assert summary.loc["steady_state", "days beating eNMPC"] == 3
    assert summary.loc["enmpc", "days beating eNMPC"] == 0
    assert "gap to eNMPC [%]" in summary
    assert len(figures.suspicious_days(table)) == 3
    pivot = figures.savings_pivot(table)
    assert pivot["suspicious"].all() and (pivot["steady_state"] == 0.0).all()


def test_day_figures_show_every_controller_and_mark_an_unfinished_day(store):
    traj = store.trajectories("full")
    day = traj["scenario"].iloc[0]
    for fig in (figures.day_power_figure(traj, day), figures.day_constraints_figure(traj, day)):
        labels = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
        assert labels[:3] == ["steady_state", "blowup (stopped at step 3)", "shifter"]
        assert all(ax.get_xlabel() == "" or "[h]" in ax.get_xlabel() for ax in fig.axes)
        assert all("[" in ax.get_ylabel() for ax in fig.axes)  # every panel states its unit
