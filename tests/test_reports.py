"""The generated report: notebook built, executed headless and exported; figures and tables from the store."""

from __future__ import annotations

import base64
import re
import sys

import nbformat
import numpy as np
import pandas as pd
import pytest
from registering import controllers_registered
from stored import write_training

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.experiment import ControllerSpec, Experiment
from benchmark.metrics import derive_relative_kpis, iqm
from benchmark.runner import run_experiment
from benchmark.scenarios import get_set, set_day_types
from benchmark.store import Store
from benchmark.tables import kpi_table
from reports import against_rule, budgets, capture, fig_capture, fig_days, fig_learning, opportunity, sections, tables
from reports.build import SECTIONS, build_report, make_notebook
from reports.curves import curve_band, iqm_with_ci
from reports.data import default_day, load_run, resolve_day
from reports.readme import END, HEADLINE_COLUMNS, START, headline_table, update_readme


@pytest.fixture(scope="module", autouse=True)
def _fixture_controllers():
    # blowup fails at step 3
    with controllers_registered(shifter="fixture_controllers:OverProducer", blowup="fixture_controllers:Raiser"):
        yield

FIGURES = ("capture_strip", "learning_curves", "day_power", "day_constraints", "compute")


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Store:
    """Run 'full': steady state, an over-producer and a controller that fails at step 3 on the 3 epex3 days,
    plus direct_rl curves for 3 seeds. The over-producer is also the run's bound (eNMPC would take minutes a day):
    it costs more than the steady state, so no day has an opportunity and the steady state "beats the bound"
    on every day. Run 'bare': the steady state alone, no bound, no curves."""
    store = Store(tmp_path_factory.mktemp("report") / "s.db")
    specs = (ControllerSpec("steady_state"), ControllerSpec("shifter"), ControllerSpec("blowup"))
    full = Experiment("full", specs, scenarios=("epex3",), bound=ControllerSpec("shifter"))
    assert run_experiment(full, store, "full", executor_spec="inline", progress=False).failed == 3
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
        write_training(store, "full", "direct_rl", seed, curve)
    for seed in range(2):  # rl_lmpc in the layout training writes now (capture, candidates, a shipped checkpoint)
        curve = _new_layout_curve(seed)
        meta = {"best_timesteps": 4000, "best_capture_pct": float(curve["eval_capture_pct"].iloc[4]),
                "final_capture_pct": float(curve["eval_capture_pct"].iloc[-1]), "timesteps": 5000,
                "wall_time_s": 50.0, "eval_time_s": 10.0, "config": {"algo": "TD3", "steps": 6000}}
        write_training(store, "full", "rl_lmpc", seed, curve.drop(columns=["controller", "seed"]), meta)
    bare = Experiment("bare", (ControllerSpec("steady_state"),), scenarios=("epex3",), bound=None)
    run_experiment(bare, store, "bare", executor_spec="inline", progress=False)
    return store


def _new_layout_curve(seed: int, agent: str = "rl_lmpc") -> pd.DataFrame:
    """A learning curve as `agents.training.train` writes it: evaluations every 1000 steps, the first two before
    learning_starts (not candidates), capture rising from −40 % to 90 % (+5 per seed)."""
    steps = np.arange(0, 5001, 1000)
    return pd.DataFrame(
        {
            "controller": agent,
            "seed": seed,
            "timesteps": steps,
            "eval_capture_pct": np.array([-40.0, 10.0, 40.0, 70.0, 85.0, 90.0]) + 5.0 * seed,
            "eval_savings_pct": np.linspace(-1.0, 3.0, steps.size),
            "eval_return": np.linspace(-5.0, -1.0, steps.size),
            "eval_cost": np.linspace(1100.0, 950.0, steps.size),
            "eval_violation_h": np.linspace(2.0, 0.1, steps.size),
            "eval_terminal_dev_pct": np.linspace(5.0, 0.5, steps.size),
            "eval_failed_days": 0,
            "eval_solver_failures": 0,
            "candidate": steps > 1000,
            "wall_time_s": 10.0 * (1.0 + steps / 1000.0),
            "train_time_s": 5.0 * (1.0 + steps / 1000.0),
        }
    )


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


def _headings(text: str) -> list[int]:
    """Where each section heading sits in the report's text, in the order of SECTIONS."""
    return [text.index(heading) for heading, _, _ in SECTIONS]


def test_report_of_a_run_with_curves_leads_with_capture_and_has_every_figure(store, tmp_path):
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
    # The first figure of the report is the per-day capture strip.
    assert base64.b64decode(images[0]) == (tmp_path / "out" / "fig_capture_strip.png").read_bytes()
    text = _text(html)
    # Header first, then the capture section, then the others in order.
    positions = _headings(text)
    assert SECTIONS[0][0].startswith("1. Capture") and positions == sorted(positions)
    assert text.index("cells: 9 (6 ok, 3 failed) on 3 days") < positions[0]
    capture_part = text[positions[0] : positions[1]]
    for column in capture.CAPTURE_COLUMNS:
        assert column in capture_part
    assert "bound (100 %): shifter" in capture_part and "Reference (0 %): steady_state" in capture_part
    assert "per market and per day type" in capture_part and "epex_da (0/3 d)" in capture_part
    assert "3 days, 0 with opportunity" in capture_part
    assert "KPIs per controller" in text and "Savings vs the economic steady state [%] per day" in text
    assert "capture [%]" in text[positions[4] :] and "gap to" not in text
    for controller in ("steady_state", "shifter"):
        assert controller in capture_part
    assert "No RL learning curves" not in text
    assert "Failed cells (3)" in text and "controller blew up on purpose" in text
    assert sys.executable in text
    # Default day: the most volatile of the run (largest price spread), computed here from the scenarios.
    volatile = max(get_set("epex3"), key=lambda s: float(np.ptp(s.prices)))
    assert f"Day {volatile.name} " in text


def test_report_of_a_bare_run_says_what_is_missing(store, tmp_path):
    """The report's sections on a run with no bound, no curves and no trainings: every section still shows, and
    says what is missing. The section calls are the notebook's (SECTIONS), run in this process: executing them
    headless in a kernel is what the report test above checks, at ≈5 s a build."""
    import matplotlib.pyplot as plt

    from reports import seed_claims
    from reports.display import NamedFigure

    data = load_run(store.path, "bare", tmp_path)
    namespace = {"capture": capture, "sections": sections, "seed_claims": seed_claims, "data": data,
                 "DAY": resolve_day(data.table["scenario"], None, data.trajectories)}
    texts, figures = [], []
    for _, _, call in SECTIONS:
        items = list(eval(call, namespace))
        assert items, call  # every section shows something, if only what is missing
        part = []
        for item in items:
            if isinstance(item, NamedFigure):
                figures.append(item.name)
                plt.close(item.figure)
            else:
                part.append(_text(item if isinstance(item, str) else item.to_html()).replace("`", ""))
        texts.append(" ".join(part))
    capture_part, text = texts[0], " ".join(texts)
    assert "no perfect-information bound in this run, so capture is undefined" in capture_part
    assert "This run has no bound cells, so there is no per-day capture to show" in capture_part
    assert "No RL learning curves in this run: run python -m benchmark train" in texts[1]
    assert "No RL training records in this run" in texts[5]
    assert "No perfect-information bound (eNMPC) in this run" in texts[4]
    assert "KPIs per controller" in text
    assert "learning_curves" not in figures and "capture_strip" not in figures
    assert {"day_power", "day_constraints"} <= set(figures)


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
    assert all(len(src.splitlines()) <= 6 for src in code)  # logic lives in reports/
    # After the header cell, the first section is capture; its heading comes before every other one.
    headings = [c.source.splitlines()[0] for c in nb.cells if c.cell_type == "markdown" and c.source.startswith("## ")]
    assert headings[0] == "## 1. Capture of the perfect-information saving" and len(headings) == len(SECTIONS)
    header = next(i for i, c in enumerate(nb.cells) if "header_section" in c.source)
    first_section = next(i for i, c in enumerate(nb.cells) if "_section(" in c.source and i > header)
    assert "capture.capture_section(data)" in nb.cells[first_section].source


# --------------------------------------------------------------------------------------------- pure pieces


def test_day_choice_takes_the_largest_spread_and_accepts_a_date():
    traj = pd.DataFrame(
        {
            "scenario": ["m/2024-01-01"] * 3 + ["m/2024-01-02"] * 3,
            "price": [10.0, 50.0, 20.0, -30.0, 40.0, 0.0],
        }
    )
    assert default_day(traj) == "m/2024-01-02"
    assert resolve_day(traj["scenario"], None, traj) == "m/2024-01-02"
    assert resolve_day(traj["scenario"], "2024-01-01") == "m/2024-01-01"
    with pytest.raises(ValueError, match="m/2024-01-01, m/2024-01-02"):
        resolve_day(traj["scenario"], "2024-02-01")


def test_iqm_band_matches_the_suite_iqm_and_covers_it():
    values = [1.0, 2.0, 3.0, 4.0, 100.0]
    centre, low, high = iqm_with_ci(values)
    assert centre == pytest.approx(iqm(values))
    assert low <= centre <= high
    assert np.isnan(iqm_with_ci([3.0])[1])


def test_learning_curve_reference_line_only_when_comparable():
    curves = pd.DataFrame(
        {
            "controller": "direct_rl",
            "seed": np.repeat([0, 1], 3),
            "timesteps": np.tile([0, 100, 200], 2),
            "eval_return": [-9.0, -5, -3, -8, -6, -2],
        }
    )
    fig, notes = fig_learning.learning_curve_figure(curves)
    assert not [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert "evaluation return" in notes[0] and "no eNMPC return reference" in notes[1]
    fig, notes = fig_learning.learning_curve_figure(curves.assign(enmpc_return=-1.0))
    dashed = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 1 and dashed[0].get_ydata()[0] == -1.0
    band = curve_band(curves)
    assert band["seeds"].tolist() == [2, 2, 2] and band["iqm"].tolist() == [-8.5, -5.5, -2.5]


def _labelled_lines(ax) -> dict[str, list]:
    lines: dict[str, list] = {}
    for line in ax.get_lines():
        lines.setdefault(line.get_label(), []).append(line)
    return lines


def test_learning_curve_shows_capture_against_steady_state_and_bound():
    curves = pd.concat([_new_layout_curve(s, a) for a in ("direct_rl", "rl_lmpc") for s in range(3)])
    policies = pd.DataFrame({"controller": "direct_rl", "seed": [0, 1], "algo": "TD3",
                             "meta": ['{"best_timesteps": 4000}', '{"best_timesteps": 3000}']})
    fig, notes = fig_learning.learning_curve_figure(curves, policies=policies)
    axes = np.array(fig.axes).reshape(2, 2)
    assert "validation capture [%]" in axes[0, 0].get_ylabel() and "violation" in axes[1, 0].get_ylabel()
    for ax in axes[0]:
        lines = _labelled_lines(ax)
        assert [ln.get_ydata()[0] for ln in lines[fig_learning.STEADY_STATE_LABEL]] == [0.0]
        assert [ln.get_ydata()[0] for ln in lines[fig_learning.BOUND_LABEL]] == [100.0]
        low, high = ax.get_ylim()
        assert low < -40.0 and high > 100.0
        # The steps before learning_starts (the evaluations at 0 and 1000) are shaded.
        spans = [p for p in ax.patches if p.get_label() == fig_learning.NOT_CANDIDATE_LABEL]
        assert len(spans) == 1 and spans[0].get_x() == 0.0 and spans[0].get_width() == 1000.0
    # The shipped checkpoints of direct_rl's seeds 0 and 1 sit on their curves, in both rows.
    stars = _labelled_lines(axes[0, 0])[fig_learning.CHECKPOINT_LABEL]
    assert sorted((ln.get_xdata()[0], ln.get_ydata()[0]) for ln in stars) == [(3000.0, 75.0), (4000.0, 85.0)]
    assert len(_labelled_lines(axes[1, 0])[fig_learning.CHECKPOINT_LABEL]) == 2
    assert fig_learning.CHECKPOINT_LABEL not in _labelled_lines(axes[0, 1])
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    for label in (fig_learning.STEADY_STATE_LABEL, fig_learning.BOUND_LABEL, fig_learning.NOT_CANDIDATE_LABEL,
                  fig_learning.CHECKPOINT_LABEL):
        assert label in legend
    assert not [n for n in notes if "main panel shows" in n]  # no fallback
    assert "direct_rl: stars mark the shipped checkpoint of 2 of 3 seed(s)" in " ".join(notes)
    assert "rl_lmpc: no policy meta with `best_timesteps`" in " ".join(notes)
    assert any(n.startswith("Second row: hours per validation day in violation") for n in notes)


def test_learning_curve_falls_back_to_savings_then_return_and_says_so():
    new = pd.concat([_new_layout_curve(s) for s in range(2)])
    no_bound = new.assign(eval_capture_pct=np.nan)
    fig, notes = fig_learning.learning_curve_figure(no_bound)
    ax = fig.axes[0]
    assert "validation savings" in ax.get_ylabel()
    assert (fig_learning.BOUND_LABEL not in _labelled_lines(ax)
            and fig_learning.STEADY_STATE_LABEL in _labelled_lines(ax))
    assert "pooled validation savings" in notes[0] and "trained without the eNMPC bound" in notes[0]
    old = new.loc[:, ["controller", "seed", "timesteps", "eval_return", "eval_cost", "wall_time_s"]]
    fig, notes = fig_learning.learning_curve_figure(old)
    assert "evaluation return" in fig.axes[0].get_ylabel() and "evaluation cost" in fig.axes[1].get_ylabel()
    assert "evaluation return" in notes[0] and "an older store" in notes[0]
    labels = {ln.get_label() for ax in fig.axes for ln in ax.get_lines()}
    assert not labels & {fig_learning.BOUND_LABEL, fig_learning.STEADY_STATE_LABEL, fig_learning.NOT_CANDIDATE_LABEL}
    assert tables.sample_efficiency_seeds(None, old).empty
    assert "record no validation capture" in sections.sample_efficiency_items(pd.DataFrame(), old)[0]


def _hand_curve(agent: str, seed: int, capture: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"controller": agent, "seed": seed, "timesteps": [0, 1000, 2000, 3000, 4000],
                         "eval_capture_pct": capture, "candidate": [False, True, True, True, True]})


def test_sample_efficiency_by_hand_counts_censored_seeds_at_the_budget():
    curves = pd.concat([
        # Over the candidates (from 1000 on), 3-evaluation rolling means:
        _hand_curve("direct_rl", 0, [0.0, 60.0, 60.0, 90.0, 90.0]),  # 70, 80: 50 % at 3000, 80 % at 4000
        _hand_curve("direct_rl", 1, [0.0, 30.0, 60.0, 60.0, 60.0]),  # 50, 60: 50 % at 3000, never 80 %
        # Candidates 100, 0, 0, 0: rolling 33.3, 0; the 100 % at step 0 is no candidate and does not count.
        _hand_curve("direct_rl", 2, [100.0, 100.0, 0.0, 0.0, 0.0]),
        _hand_curve("direct_rl", 3, [0.0] * 5),  # never
        _hand_curve("rl_lmpc", 0, [np.nan] * 5),  # trained without the bound: left out
    ])
    meta = ['{"best_capture_pct": 90.0, "final_capture_pct": 90.0, "config": {"steps": 5000}}',
            '{"timesteps": 5000}', '{"config": {"steps": 5000}}']
    policies = pd.DataFrame({"controller": "direct_rl", "seed": [0, 1, 3], "algo": "TD3", "meta": meta})
    seeds = tables.sample_efficiency_seeds(policies, curves).set_index("seed")
    assert set(seeds["controller"]) == {"direct_rl"}
    # Seed 2 has no policy meta: its budget is the end of its curve.
    assert seeds["budget"].tolist() == [5000.0, 5000.0, 4000.0, 5000.0]
    assert seeds["steps_to_50"].tolist() == [3000.0, 3000.0, 4000.0, 5000.0]
    assert seeds["steps_to_50_censored"].tolist() == [False, False, True, True]
    assert seeds["steps_to_80"].tolist() == [4000.0, 5000.0, 4000.0, 5000.0]
    assert seeds["steps_to_80_censored"].tolist() == [False, True, True, True]
    # Best: the meta's, else the best candidate (seed 2's 100 % at step 0 is no candidate); final: the last.
    assert seeds["best_capture_pct"].tolist() == [90.0, 60.0, 100.0, 0.0]
    assert seeds["final_capture_pct"].tolist() == [90.0, 60.0, 0.0, 0.0]
    table = tables.sample_efficiency_table(seeds.reset_index())
    row = table.loc["direct_rl"]
    assert row["seeds"] == 4 and row["budget [steps]"] == "4000–5000"
    assert row["steps to 50 % IQM [95 % CI]"].startswith("3500 [")  # middle two of 3000, 3000, 4000, 5000
    assert row["steps to 80 % IQM [95 % CI]"].startswith("4500 [")  # of 4000, 4000, 5000, 5000
    assert row["censored at 50 %"] == 2 and row["censored at 80 %"] == 3
    assert row["best validation capture IQM [%]"].startswith("75.0 [")  # of 0, 60, 90, 100
    assert row["final validation capture IQM [%]"].startswith("30.0 [")  # of 0, 0, 60, 90


def test_stored_curves_of_both_layouts_make_the_figure_and_the_training_tables(store):
    data = load_run(store.path, "full")
    stored = data.curves[data.curves["controller"] == "rl_lmpc"]
    assert stored["candidate"].tolist() == ([False, False] + [True] * 4) * 2  # booleans survive the JSON extra
    _, notes = fig_learning.learning_curve_figure(data.curves, data.table, data.policies)
    text = " ".join(notes)
    assert "direct_rl: its curves record no `eval_capture_pct`" in text
    assert "rl_lmpc: stars mark the shipped checkpoint of 2 of 2 seed(s)" in text
    items = sections.compute_section(data)
    styled = [i for i in items if hasattr(i, "caption")]
    efficiency = next(i.data for i in styled if i.caption.startswith("Sample efficiency of the RL agents"))
    # Rolling means from 2000 on: 3.3, 40, 65, 81.7 (seed 0) and 8.3, 45, 70, 86.7 (seed 1).
    assert efficiency.loc["rl_lmpc", "steps to 50 % IQM [95 % CI]"] == "4000 [4000, 4000]"
    assert efficiency.loc["rl_lmpc", "steps to 80 % IQM [95 % CI]"] == "5000 [5000, 5000]"
    assert efficiency.loc["rl_lmpc", "censored at 80 %"] == 0
    assert efficiency.loc["rl_lmpc", "budget [steps]"] == "6000"  # the budget asked, not the steps taken
    assert "direct_rl" not in efficiency.index  # its old curves record no capture
    assert any(isinstance(i, str) and "*censored*" in i for i in items)


def test_constraint_figure_draws_every_bound(store):
    traj = store.trajectories("full")
    fig = fig_days.day_constraints_figure(traj, traj["scenario"].iloc[0])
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


def test_kpi_summary_counts_days_a_controller_beat_the_bound(store):
    # The bound of run 'full' is the over-producer: the steady state is cheaper on every day.
    table = kpi_table(store, "full")
    summary = tables.kpi_summary(table, "EUR")
    assert summary.loc["steady_state", "days beating the bound"] == 3
    assert summary.loc["shifter", "days beating the bound"] == 0
    assert "capture [%]" in summary and not [c for c in summary if "gap" in c]
    assert (summary["capture [%]"] == "–").all()  # no day has an opportunity
    beaten = tables.suspicious_days(table)
    assert len(beaten) == 3 and set(beaten["controller"]) == {"steady_state"}
    assert (beaten["adjusted cost"] < beaten["bound cost"]).all()
    pivot = tables.savings_pivot(table)
    assert pivot["suspicious"].all() and (pivot["steady_state"] == 0.0).all()
    assert (pivot["opportunity"] < 0).all()  # the over-producer costs more than the reference
    bare = tables.kpi_summary(kpi_table(store, "bare"), "EUR")
    assert bare.loc["steady_state", "days beating the bound"] == "–"


def test_day_figures_show_every_controller_and_mark_an_unfinished_day(store):
    traj = store.trajectories("full")
    day = traj["scenario"].iloc[0]
    for fig in (fig_days.day_power_figure(traj, day), fig_days.day_constraints_figure(traj, day)):
        labels = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
        assert labels[:3] == ["steady_state", "blowup (stopped at step 3)", "shifter"]
        assert all(ax.get_xlabel() == "" or "[h]" in ax.get_xlabel() for ax in fig.axes)
        assert all("[" in ax.get_ylabel() for ax in fig.axes)  # every panel states its unit


# --------------------------------------------------------------------------------------------- capture

_DAYS = {t: name for name, t in set_day_types("epex3").items()}  # day type -> epex_da scenario name
V, N, C = _DAYS["volatile"], _DAYS["negative"], _DAYS["calm"]
X = "mymarket/2024-01-01"  # no bundled market: no day type, no currency


def _fake_table(cells, refs) -> pd.DataFrame:
    """A KPI table as kpi_table derives it, from (controller, scenario, seed, adjusted cost[, status]) cells and
    scenario -> (reference, nominal, bound) costs. Every day has 20 MWh at a mean |price| of 50: 1000 at stake,
    so a day has an opportunity when the bound saves at least 5."""
    rows = []
    for controller, scenario, seed, adjusted, *status in cells:
        row = {
            "controller": controller,
            "scenario": scenario,
            "scenario_hash": scenario,
            "seed": seed,
            "status": status[0] if status else "ok",
            "cost": adjusted,
            "adjusted_cost": adjusted,
            "mean_abs_price": 50.0,
            "terminal_dev_pct": 0.0,
            "terminal_sump_dev_mol": 0.0,
            "solver_failures": 0,
            "solve_p50_s": 0.001,
        }
        for c in PATH_CONSTRAINTS:
            row[f"viol_{c.name}_time_s"] = row[f"viol_{c.name}_integral"] = 0.0
        rows.append(row)
    references = pd.DataFrame(
        [(h, ref, nom, bound, 20.0, ref) for h, (ref, nom, bound) in refs.items()],
        columns=["scenario_hash", "reference_cost", "nominal_cost", "bound_cost", "reference_energy_mwh",
                 "reference_electricity_cost"],
    ).set_index("scenario_hash")
    return derive_relative_kpis(pd.DataFrame(rows), references)


@pytest.fixture(scope="module")
def fake() -> pd.DataFrame:
    """Four days: V (bound saves 100), N (40), C (2: no opportunity), X (no bound). lmpc captures 50 % of V and
    nothing of N; direct_rl has three seeds (40, 60, 80 % of V) and loses 300 on N (capture −750 %)."""
    refs = {V: (1000.0, 1100.0, 900.0), N: (1000.0, 1100.0, 960.0), C: (1000.0, 1100.0, 998.0),
            X: (1000.0, 1100.0, np.nan)}
    cells = [("steady_state", d, 0, 1000.0) for d in (V, N, C, X)]
    cells += [("enmpc", V, 0, 900.0), ("enmpc", N, 0, 960.0), ("enmpc", C, 0, 998.0)]
    cells += [("lmpc", V, 0, 950.0), ("lmpc", N, 0, 1000.0), ("lmpc", C, 0, 999.0), ("lmpc", X, 0, 990.0)]
    for seed, cost in enumerate((960.0, 940.0, 920.0)):
        cells += [("direct_rl", V, seed, cost), ("direct_rl", N, seed, 1300.0), ("direct_rl", C, seed, 1000.0)]
    cells += [("blowup", V, 0, np.nan, "failed")]
    return _fake_table(cells, refs)


def test_day_opportunities_are_sorted_and_say_why_capture_is_missing(fake):
    days = opportunity.day_opportunities(fake)
    assert list(days.index) == [V, N, C, X]  # largest opportunity first, the day without a bound last
    assert days["opportunity"].iloc[:3].tolist() == pytest.approx([100.0, 40.0, 2.0])
    assert days["status"].tolist() == ["opportunity", "opportunity", "no opportunity", "no bound"]
    assert days.loc[V, "day_type"] == "volatile" and days.loc[X, "day_type"] == opportunity.NO_DAY_TYPE
    assert days.loc[V, "currency"] == "EUR" and days.loc[X, "market"] == "mymarket"


def test_capture_strip_has_one_row_per_day_and_marks_days_without_opportunity(fake):
    fig = fig_capture.capture_strip_figure(fake)
    ax, ax_o = fig.axes[:2]
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert len(labels) == 4 and labels[0].startswith(V.split("/")[1]) and "volatile" in labels[0]
    assert labels[3] == "2024-01-01 (mymarket)"
    notes = [t.get_text() for t in ax.texts]
    assert "no opportunity (2.00 EUR)" in notes and "no bound on this day: capture undefined" in notes
    # Grey bands only on the two rows without capture (rows 2 and 3), across both panels.
    bands = sorted(round(p.get_y() + p.get_height() / 2, 3) for p in ax.patches)
    assert bands == [2.0, 3.0]
    assert len(ax_o.patches) == 2 + 3  # the two bands and the bars of the three days with a known bound
    low, high = fig_capture.CAPTURE_RANGE
    points = {}
    for line in ax.get_lines():
        x, y = line.get_xdata(), line.get_ydata()
        if line.get_marker() in ("o", "<", ">") and len(x) == 1:
            points.setdefault(round(float(y[0])), []).append((float(x[0]), line.get_marker()))
    # Row 0 (V): steady state 0, lmpc 50, direct_rl seed mean 60, eNMPC 100.
    assert sorted(x for x, _ in points[0]) == pytest.approx([0.0, 50.0, 60.0, 100.0])
    # Row 1 (N): direct_rl's −750 % sits on the left edge, pointing out, with its value printed.
    assert (low, "<") in points[1] and "-750" in notes
    assert all(low <= x <= high for row in points.values() for x, _ in row)
    assert 2 not in points and 3 not in points  # no capture on the grey rows
    # direct_rl has three seeds on V: a line over their range (40 … 80 %).
    ranges = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == 2 and ln.get_linestyle() == "-"
              and abs(float(np.mean(ln.get_ydata()))) < 0.5]
    assert [sorted(ln.get_xdata().tolist()) for ln in ranges] == [pytest.approx([40.0, 80.0])]


def test_capture_table_per_controller(fake):
    frame = capture.capture_table(fake)
    assert list(frame.columns) == list(capture.CAPTURE_COLUMNS)
    assert list(frame.index) == ["steady_state", "lmpc", "enmpc", "direct_rl"]  # the failed-only one is left out
    col = "capture IQM [95 % CI] (%)"
    assert frame.loc["enmpc", col] == "100.0 (n < 10)" and frame.loc["steady_state", col] == "0.0 (n < 10)"
    assert frame.loc["lmpc", col] == "25.0 (n < 10)"  # IQM of 50 and 0
    assert frame.loc["direct_rl", col] == "-345.0 (n < 10)"  # IQM of the seed mean 60 and −750
    assert frame.loc["lmpc", "days with opportunity / days"] == "2 / 4"
    assert frame.loc["direct_rl", "days with opportunity / days"] == "2 / 3"
    # Pooled over days: lmpc saves 50 + 0 + 1 + 10 of 4 × 1000 at stake.
    assert capture.controller_summary(fake).loc["lmpc", "pooled_savings_pct"] == pytest.approx(100 * 61 / 4000)
    assert frame.loc["enmpc", "pooled savings vs economic steady state (%)"] == "4.73"  # 142 of 3000
    # Every saving of the fake is electricity (its cells end on target).
    assert frame.loc["enmpc", "of it electricity (%)"] == "4.73"
    assert frame.loc["enmpc", "of it inventory (%)"] == "0.00"
    assert frame.loc["lmpc", "savings vs nominal, IQM (%)"] == "10.55 (n < 10)"  # IQM of 15, 10, 10.1, 11


def test_every_controller_is_set_against_the_rule_on_the_days_both_have_a_capture(fake):
    """The rule captures 50 % of V and 25 % of N; direct_rl's seeds 40, 60, 80 % on V and −750 % on N."""
    refs = {V: (1000.0, 1100.0, 900.0), N: (1000.0, 1100.0, 960.0)}
    rule = _fake_table([("rule_lmpc", V, 0, 950.0), ("rule_lmpc", N, 0, 990.0)], refs)
    table = pd.concat([fake, rule], ignore_index=True)
    metas = {("direct_rl", s): {"config": {"demonstrations": {"days": 20}}} for s in range(3)}
    comparison = against_rule.rule_comparison(table, metas).set_index("controller")
    assert list(comparison.index) == ["lmpc", "direct_rl"]  # neither the reference, the bound nor the rule
    assert comparison.loc["lmpc", "days"] == 2 and comparison.loc["lmpc", "demonstrations"] == ""
    assert comparison.loc["lmpc", "gain_iqm"] == pytest.approx(-12.5)  # 0 on V, −25 on N
    assert comparison.loc["direct_rl", "gain_iqm"] == pytest.approx((10.0 - 775.0) / 2)
    # direct_rl beats the rule with two seeds of three on V, never on N.
    assert comparison.loc["direct_rl", "p_beats_rule"] == pytest.approx((2 / 3 + 0.0) / 2)
    assert comparison.loc["direct_rl", "demonstrations"] == "rule, 20 days"
    assert np.isnan(comparison.loc["direct_rl", "p_ci_low"])  # two days: no interval
    shown = against_rule.rule_comparison_display(comparison.reset_index())
    assert shown.loc["direct_rl", "P(beats the rule on a day) [95 % CI] (%)"] == "33"
    markdown = against_rule.against_rule_markdown(comparison.reset_index()).splitlines()
    assert markdown[0].startswith("| controller | days | demonstrations | gain over the rule")
    assert markdown[3] == "| direct_rl | 2 | rule, 20 days | -382.5 | 33 |"
    assert against_rule.rule_comparison(fake).empty  # no rule in the run: nothing to compare with


def test_the_probability_of_beating_the_rule_has_a_bootstrap_interval():
    days = [f"epex_da/2024-02-{d:02d}" for d in range(1, 13)]
    refs = {d: (1000.0, 1100.0, 900.0) for d in days}
    cells = [("rule_lmpc", d, 0, 950.0) for d in days]  # 50 % every day
    cells += [("rl_lmpc", d, s, 940.0 if (i + s) % 2 else 960.0) for i, d in enumerate(days) for s in range(2)]
    comparison = against_rule.rule_comparison(_fake_table(cells, refs)).set_index("controller")
    row = comparison.loc["rl_lmpc"]
    assert row["p_beats_rule"] == pytest.approx(0.5) and row["gain_iqm"] == pytest.approx(0.0)
    assert 0.0 <= row["p_ci_low"] < 0.5 < row["p_ci_high"] <= 1.0


def test_capture_against_the_budget_groups_an_agents_budgets_and_censors_levels_not_reached():
    days = [f"epex_da/2024-02-{d:02d}" for d in range(1, 13)]
    refs = {d: (1000.0, 1100.0, 900.0) for d in days}
    cells = [("rule_lmpc", d, 0, 950.0) for d in days]  # 50 % every day
    captures = {"rl_lmpc": 10.0, "rl_lmpc_30k": 40.0, "rl_lmpc_100k": 60.0, "rl_lmpc_demo": 20.0,
                "rl_lmpc_demo_30k": 30.0, "direct_rl": -5.0}
    cells += [(name, d, s, 1000.0 - capture) for name, capture in captures.items() for d in days for s in range(2)]
    table = _fake_table(cells, refs)

    def meta(steps: int, demonstrations: int = 0, agent: str = "rl_lmpc") -> dict:
        return {"config": {"agent": agent, "algo": "TD3", "seed": 0, "steps": steps, "eval_every": steps // 10,
                           "demonstrations": {"days": demonstrations} if demonstrations else None}}

    metas = {("rl_lmpc", 0): meta(10_000), ("rl_lmpc_30k", 0): meta(30_000), ("rl_lmpc_100k", 0): meta(100_000),
             ("rl_lmpc_demo", 0): meta(10_000, 20), ("rl_lmpc_demo_30k", 0): meta(30_000, 20),
             ("direct_rl", 0): meta(10_000, agent="direct_rl")}
    rows = budgets.budget_table(table, metas)
    assert rows["family"].tolist() == ["rl_lmpc"] * 3 + ["rl_lmpc_demo"] * 2  # direct_rl: one budget, not shown
    assert rows["steps"].tolist() == [10_000, 30_000, 100_000, 10_000, 30_000]
    assert rows["capture_iqm"].tolist() == pytest.approx([10.0, 40.0, 60.0, 20.0, 30.0])
    assert rows["p_beats_rule"].tolist() == pytest.approx([0.0, 0.0, 1.0, 0.0, 0.0])
    shown = budgets.budget_display(rows, rule_capture=50.0).set_index("controller")
    assert shown.loc["rl_lmpc", "steps to 50 %"] == "100000" == shown.loc["rl_lmpc", "steps to the rule"]
    assert shown.loc["rl_lmpc_demo_30k", "steps to 50 %"] == "> 30000"  # censored at the largest budget
    assert shown.loc["rl_lmpc_100k", "capture IQM [95 % CI] (%)"] == "60.0 [60.0, 60.0]"
    assert budgets.budget_table(table, {("rl_lmpc", 0): meta(10_000)}).empty
    fig = budgets.budget_figure(rows, {"rule_lmpc": 50.0, "sbm": float("nan")})
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels == ["rl_lmpc", "rl_lmpc_demo", "rule_lmpc (50.0 %)"]  # no line for a controller not run


def test_capture_groups_per_market_and_day_type(fake):
    groups = capture.group_capture(fake)
    assert list(groups.columns) == [
        ("market", "epex_da (2/3 d)"), ("market", "mymarket (0/1 d)"), ("day type", "volatile (1/1 d)"),
        ("day type", "negative (1/1 d)"), ("day type", "calm (0/1 d)"), ("day type", "no day type (0/1 d)"),
    ]
    assert groups.loc["lmpc", ("market", "epex_da (2/3 d)")] == pytest.approx(25.0)
    assert groups.loc["direct_rl", ("day type", "volatile (1/1 d)")] == pytest.approx(60.0)
    assert groups.loc["direct_rl", ("day type", "negative (1/1 d)")] == pytest.approx(-750.0)
    assert groups[("day type", "calm (0/1 d)")].isna().all()
    assert groups[("market", "mymarket (0/1 d)")].isna().all()


def test_no_bound_leaves_capture_empty_without_error():
    table = _fake_table([("steady_state", X, 0, 1000.0), ("lmpc", X, 0, 990.0)], {X: (1000.0, 1100.0, np.nan)})
    frame = capture.capture_table(table)
    assert (frame["capture IQM [95 % CI] (%)"] == "–").all()
    assert (frame["days with opportunity / days"] == "0 / 1").all()
    assert frame.loc["lmpc", "savings vs economic steady state, IQM (%)"] == "1.00 (n < 10)"
    groups = capture.group_capture(table)
    assert groups.isna().all().all()
    assert opportunity.day_opportunities(table)["status"].tolist() == ["no bound"]


def test_decision_time_over_solves_leaves_look_ups_out(fake):
    # eNMPC solves every fourth step (2 s) and looks its plan up in between (1 ms).
    traj = pd.DataFrame(
        {
            "controller": "enmpc",
            "scenario": np.repeat([V, N, C], 8),
            "seed": 0,
            "solve_time_s": np.tile([2.0, 0.001, 0.001, 0.001], 6),
            "solved": np.tile([True, False, False, False], 6),
        }
    )
    summary = capture.controller_summary(fake, traj)
    assert summary.loc["enmpc", "median_solve_ms"] == pytest.approx(2000.0)
    assert summary.loc["lmpc", "median_solve_ms"] == pytest.approx(1.0)  # no trajectories: the cells' medians


def test_headline_table_has_the_new_columns_and_explains_each(store):
    text = headline_table(store, "full")
    lines = text.splitlines()
    header = [h.strip().replace("\\|", "|") for h in re.split(r"(?<!\\)\|", lines[0])[1:-1]]
    assert header == [
        "controller", "days", "capture IQM [95 % CI] (%)", "pooled savings vs economic steady state (%)",
        "of it electricity (%)", "of it inventory (%)", "savings vs nominal (%)", "days with opportunity",
        "violation time (h/day)", "max |terminal tank dev| (%)", "|terminal sump dev| (mol)", "solver failures",
        "median decision time over solves (ms)",
    ]
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[1:-1]] for r in lines[2:] if r.startswith("| ")}
    assert set(rows) == {"steady_state", "shifter"}  # the failed-only controller has no row
    for row in rows.values():
        assert len(row) == len(header)
        assert row[1] == "3" and row[2] == "–" and row[7] == "0 / 3"  # no day has an opportunity
    assert rows["steady_state"][3] == rows["steady_state"][4] == rows["steady_state"][5] == "0.00"
    # One legend line per column, in the table's order, under the table.
    legend = [ln for ln in lines if ln.startswith("- **")]
    assert len(legend) == len(header) == len(HEADLINE_COLUMNS)
    for line, name in zip(legend, header, strict=True):
        assert line.startswith(f"- **{name.replace('|', chr(92) + '|')}**: ") and len(line) > len(name) + 20
    assert lines.index(legend[0]) > max(i for i, ln in enumerate(lines) if ln.startswith("| "))
    assert "3 cell(s) failed" in text and "3 day(s) flagged suspicious" in text
    # A run without a bound: an empty capture cell, not an error.
    bare = [r for r in headline_table(store, "bare").splitlines() if r.startswith("| steady_state")]
    assert [c.strip() for c in bare[0].split("|")[1:-1]][2] == "–"


def test_update_readme_rewrites_only_the_headline_block(store, tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# Title\n\n{START}\nstale block\n{END}\n\nafter\n")
    report_dir = tmp_path / "report"
    report_dir.mkdir()
    (report_dir / "fig_day_power.png").write_bytes(b"\x89PNG fake")
    update_readme(str(store.path), "full", report_dir, readme, tmp_path / "docs")
    text = readme.read_text()
    assert text.startswith("# Title\n\n") and text.endswith(f"{END}\n\nafter\n") and "stale block" not in text
    block = text.split(START, 1)[1].split(END, 1)[0]
    assert "Reference (0 %): `steady_state` at the economic steady state" in block
    assert "bound (100 %): `shifter` with perfect price information" in block
    assert "| controller | days | capture IQM" in block and "- **solver failures**: " in block
    assert "![price, net power and production" in block and "(docs/headline_day.png)" in block
    assert (tmp_path / "docs" / "headline_day.png").read_bytes() == b"\x89PNG fake"
    update_readme(str(store.path), "bare", report_dir, readme, tmp_path / "docs")
    assert "no perfect-information bound in this run" in readme.read_text()


HOSTILE = "z`<img src=x onerror=alert(1)>`"


def test_the_report_escapes_every_user_supplied_name_and_message(tmp_path, registered):
    from datetime import datetime, timedelta

    start = datetime(2024, 3, 4)
    prices = tmp_path / "d<img src=x onerror=alert(3)>.csv"
    prices.write_text("timestamp,price,currency\n" + "".join(
        f"{(start + timedelta(hours=h)).isoformat()},{50 + 40 * (h > 16)},E<b>UR\n" for h in range(24)))
    registered("c<img src=x onerror=alert(2)>", "fixture_controllers:Raiser")
    specs = (ControllerSpec("steady_state"), ControllerSpec("shifter"),
             ControllerSpec("c<img src=x onerror=alert(2)>", {"message": "<script>alert(4)</script>"}))
    experiment = Experiment("e<img src=x onerror=alert(5)>", specs, scenarios=(str(prices),),
                            bound=ControllerSpec("shifter"))
    store = Store(tmp_path / "s.db")
    run_experiment(experiment, store, HOSTILE, executor_spec="inline", progress=False)
    html = build_report(store.path, HOSTILE, out_dir=tmp_path / "out").read_text()
    assert not re.search(r"<img[^>]*onerror", html) and "<script>alert" not in html and "<b>UR" not in html
    assert "onerror=alert(1)" in html  # shown, as text


def test_markdown_escapes_keep_names_literal():
    from nbconvert.filters import markdown2html

    from reports.display import md_code, md_text

    assert markdown2html(md_code(HOSTILE)).strip() == "<p><code>z`&lt;img src=x onerror=alert(1)&gt;`</code></p>"
    assert markdown2html(md_code("a_b\n\n<b>x</b>")).strip() == "<p><code>a_b &lt;b&gt;x&lt;/b&gt;</code></p>"
    assert markdown2html(md_text("epex_da/2024 [b](javascript:x) ![i](y) <i>")).strip() == \
        "<p>epex_da/2024 [b](javascript:x) ![i](y) &lt;i&gt;</p>"
