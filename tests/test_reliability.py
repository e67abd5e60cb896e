"""Never a wrong number: a cell is what actually ran (the registered target and its source), a price day's name is
unique in a run, and bad input stops the run before any cell with a message that names it."""

from __future__ import annotations

import os
import re
import sys
import time
from datetime import datetime, timedelta

import pandas as pd
import pytest

from benchmark.cells import Cell
from benchmark.controller import BUILT_IN_CONTROLLERS, controller_target, register_controller
from benchmark.experiment import ControllerSpec, Experiment, parse_experiment
from benchmark.plan import scenarios_for
from benchmark.plant import PlantParameters
from benchmark.runner import run_experiment
from benchmark.scenarios import get_set
from benchmark.store import Store
from benchmark.tables import kpi_table

FAKE = '''
from baselines.steady_state import SteadyStateController


class Fake(SteadyStateController):
    name = "fake"
'''


def test_a_registered_name_cannot_take_over_a_built_in_controller():
    assert "steady_state" in BUILT_IN_CONTROLLERS
    with pytest.raises(ValueError, match="'steady_state' is a built-in controller"):
        register_controller("steady_state", "fixture_controllers:OverProducer")
    with pytest.raises(ValueError, match="built-in controller"):
        parse_experiment({"register": {"lmpc": "fixture_controllers:OverProducer"},
                          "controllers": {"lmpc": {}}}, "x.toml")
    assert controller_target("steady_state") == "baselines.steady_state:SteadyStateController"
    register_controller("steady_state", "baselines.steady_state:SteadyStateController")  # the same target is fine


def test_editing_a_registered_controller_makes_new_cells(tmp_path, monkeypatch, registered):
    module = tmp_path / "user_controller_mod.py"
    module.write_text(FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    registered("user_fake", "user_controller_mod:Fake")
    day = get_set("epex3")[0]

    def cell(target: str) -> Cell:
        return Cell("user_fake", {}, day, 0, PlantParameters(), str(tmp_path / "s.db"), None, target=target)

    first = cell("user_controller_mod:Fake").cell_hash
    assert cell("user_controller_mod:Fake").cell_hash == first
    module.write_text(FAKE + "\n# a changed line\n")
    assert cell("user_controller_mod:Fake").cell_hash != first
    # Another target under the same name is another cell too.
    assert cell("baselines.steady_state:SteadyStateController").cell_hash != first
    sys.modules.pop("user_controller_mod", None)


def _csv(path, start: datetime, prices: list[float]) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["timestamp,price"] + [f"{(start + timedelta(hours=h)).isoformat()},{p}" for h, p in enumerate(prices)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_two_files_with_one_name_keep_their_days_apart(tmp_path):
    start = datetime(2024, 3, 4)
    a = _csv(tmp_path / "a" / "prices.csv", start, [50.0 + h for h in range(48)])
    b = _csv(tmp_path / "b" / "prices.csv", start, [150.0 - h for h in range(48)])
    experiment = Experiment("t", (ControllerSpec("steady_state"),), scenarios=(a, b), bound=None)
    names = sorted(s.name for s in scenarios_for(experiment, 0))
    assert names == ["a/prices/2024-03-04", "a/prices/2024-03-05", "b/prices/2024-03-04", "b/prices/2024-03-05"]
    store = Store(tmp_path / "s.db")
    summary = run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    assert summary.finished == 4
    table = kpi_table(store, "t")
    assert table["scenario"].nunique() == 4 and (table["savings_pct"] == 0.0).all()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"seeds": "0,1"}, "seeds must be a list"),
        ({"seeds": [-5]}, "distinct integers >= 0"),
        ({"seeds": [0, 0]}, "distinct integers >= 0"),
        ({"scenarios": []}, "scenarios must be a non-empty list"),
        ({"scenarios": "volatile"}, "scenarios must be a list"),
        ({"controllers": ["lmpc"]}, r"\[controllers\] must be a table of tables"),
        ({"register": {"mine": 3}}, r"\[register\] maps names"),
    ],
)
def test_malformed_experiment_files_fail_early_and_clearly(data, message):
    base = {"controllers": {"steady_state": {}}}
    with pytest.raises(ValueError, match=message):
        parse_experiment({**base, **data}, "x.toml")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--all", "--jobs", "0"], "expected an integer >= 1"),
        (["run", "--all", "--jobs", "-1"], "expected an integer >= 1"),
        (["run", "--all", "--seeds", "-1"], "distinct integers >= 0"),
        (["run", "--all", "--run-id", ""], "must not be empty"),
        (["train", "--agent", "direct_rl", "--seeds", "0"], "expected an integer >= 1"),
    ],
)
def test_bad_command_line_values_are_rejected(argv, message, capsys):
    from benchmark.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_run_exits_non_zero_when_a_cell_failed(tmp_path, capsys, registered):
    from benchmark.cli import main

    registered("raiser", "fixture_controllers:Raiser")  # fails at step 3
    store = str(tmp_path / "s.db")
    code = main(["run", "--controller", "raiser", "--scenarios", "epex3", "--executor", "inline", "--no-bound",
                 "--store", store, "--run-id", "r"])
    err = capsys.readouterr().err
    assert code == 1 and "3 cell(s) failed" in err and "benchmark show r" in err


def test_more_jobs_than_cores_are_capped_and_said(capsys, monkeypatch):
    from benchmark import commands

    monkeypatch.setattr(commands.os, "cpu_count", lambda: 2)
    assert commands._jobs(1000) == 2 and "using 2" in capsys.readouterr().err
    assert commands._jobs(1) == 1


def test_an_experiment_file_alone_runs_its_controllers(tmp_path):
    from benchmark.cli import build_parser
    from benchmark.commands import _experiment_from_args

    args = build_parser().parse_args(["run", "--experiment", "smoke"])
    assert [s.name for s in _experiment_from_args(args).controllers] == ["steady_state", "lmpc"]
    with pytest.raises(ValueError, match="say which controllers"):
        _experiment_from_args(build_parser().parse_args(["run"]))


def test_show_skips_a_run_that_never_got_a_cell(tmp_path):
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (ControllerSpec("steady_state"),), scenarios=("epex3",), bound=None)
    run_experiment(experiment, store, "full", executor_spec="inline", progress=False)
    store.ensure_run("empty", {"created_by": "a failed attempt"})
    assert store.latest_run() == "full"


def test_store_problems_are_named(tmp_path, capsys):
    from benchmark.cli import main

    text = tmp_path / "notes.db"
    text.write_text("these are not results\n" * 100)
    for argv in (["show"], ["list", "runs"], ["run", "--controller", "steady_state", "--no-bound"]):
        assert main([*argv, "--store", str(text)]) == 2
        assert "is not a result store or is damaged" in capsys.readouterr().err
    assert main(["show", "--store", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    truncated = tmp_path / "truncated.db"
    Store(truncated)
    truncated.write_bytes(truncated.read_bytes()[:1500])
    assert main(["show", "--store", str(truncated)]) == 2
    assert f"{truncated}" in capsys.readouterr().err
    missing = tmp_path / "missing" / "s.db"
    assert main(["show", "--store", str(missing)]) == 2
    assert "no result store at" in capsys.readouterr().err
    assert not missing.parent.exists()  # a read command never creates a store


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes read-only files anyway")
def test_a_read_only_store_is_named(tmp_path, capsys):
    from benchmark.cli import main

    store = tmp_path / "ro.db"
    Store(store)
    os.chmod(store, 0o444)
    try:
        assert main(["run", "--controller", "steady_state", "--no-bound", "--store", str(store)]) == 2
        assert "read-only" in capsys.readouterr().err
    finally:
        os.chmod(store, 0o644)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (ControllerSpec("steady_state", {"setpont": 3}), r"controller steady_state: unknown .*\['setpont'\]"),
        (ControllerSpec("steady_state", {"xi_tur": 0.1}), "controller steady_state: .*go together"),
        (ControllerSpec("lmpc", {"horizon": -2}), "controller lmpc: .*horizon must be an integer >= 1"),
        (ControllerSpec("lmpc", {"preview": "yes"}), "controller lmpc: .*preview = 'yes': expected bool"),
        (ControllerSpec("rule_lmpc", {"pair": 3}), r"controller rule_lmpc: unknown .*\['pair'\]"),
        (ControllerSpec("sbm", {"lmpc": {"horizn": 3}}), r"controller sbm: unknown LMPC option\(s\) \['horizn'\]"),
        (ControllerSpec("enmpc", {"replan": "often"}), "controller enmpc: .*replan"),
        (ControllerSpec("direct_rl", {"policy": "x"}), r"controller direct_rl: unknown policy option.*\[.policy.\]"),
        (ControllerSpec("lmpc", {"setpoint_mol_s": 30.0}), "cannot be built: .*outside the feasible range"),
    ],
)
def test_a_bad_controller_option_stops_the_run_before_any_cell(spec, message, tmp_path):
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (spec,), scenarios=("epex3",), bound=None)
    with pytest.raises(ValueError, match=message):
        run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    assert store.runs().empty and store.cells().empty  # no cell ran, no empty run was left behind


def test_a_register_target_that_does_not_import_stops_the_run(tmp_path, registered):
    registered("ghost", "no_such_module_anywhere:Ghost")
    experiment = Experiment("t", (ControllerSpec("ghost"),), scenarios=("epex3",), bound=None)
    with pytest.raises(ValueError, match="ModuleNotFoundError"):
        run_experiment(experiment, Store(tmp_path / "s.db"), "t", executor_spec="inline", progress=False)


def test_terminal_tables_fit_120_columns_and_print_round_off_as_zero(tmp_path, capsys):
    from benchmark.cli import main
    from benchmark.commands import _format_frame

    store = str(tmp_path / "s.db")
    day = get_set("epex3")[0].name  # one day is enough for the widths; an LMPC day gives real solve times
    assert main(["run", "--controller", "steady_state,lmpc", "--scenarios", day, "--executor", "inline", "--no-bound",
                 "--store", store, "--run-id", "r"]) == 0
    capsys.readouterr()
    for argv in (["show", "r"], ["list", "runs"], ["list", "scenarios"]):
        assert main([*argv, "--store", store]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert lines and max(len(line) for line in lines) <= 120, argv
    assert main(["list", "runs", "--store", store]) == 0
    assert re.search(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}", capsys.readouterr().out)  # an ISO time, not 1.8e+09
    text = _format_frame(pd.DataFrame({"terminal_dev_pct": [-2.771e-08, 1.25], "cost": [12.5, 3e-7]}))
    assert text.split() == ["terminal_dev_pct", "cost", "0", "12.5", "1.25", "0"]
    assert main(["show", "r", "--wide", "--store", store]) == 0
    assert max(len(line) for line in capsys.readouterr().out.splitlines()) > 120  # every column, unwrapped


@pytest.mark.parametrize("command", ["run", "list", "show", "export", "plant", "train", "report"])
def test_every_subcommand_help_describes_its_arguments_and_ends_with_an_example(command, capsys):
    import argparse

    from benchmark.cli import build_parser, main

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices[command]
    undocumented = [a.dest for a in parser._actions if not a.help]
    assert not undocumented, f"{command}: arguments without help: {undocumented}"
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert capsys.readouterr().out.rstrip().splitlines()[-1].strip().startswith("python -m benchmark " + command)


def test_a_failure_never_replaces_a_finished_cell(tmp_path):
    from dataclasses import replace

    from benchmark.cells import execute_cell
    from benchmark.controller import controller_target

    day = get_set("epex3")[0]
    store = Store(tmp_path / "s.db")
    cell = Cell("steady_state", {}, day, 0, PlantParameters(), str(store.path), None,
                target=controller_target("steady_state"))
    finished = execute_cell(cell)
    for run in ("a", "b"):
        store.ensure_run(run, {})
    store.write_cell(finished, "a")
    # Another run on the same store computed the same cell and was interrupted: its failure must not win.
    store.write_cell(replace(finished, status="failed", error="interrupted", kpis={}), "b")
    table = store.cells("b")
    assert table["status"].tolist() == ["ok"] and len(store.trajectories("b")) == 96


def test_a_user_price_file_says_its_currency_or_is_not_labelled_eur(tmp_path):
    from benchmark.scenarios import PriceFileError, load_price_file

    start = datetime(2024, 3, 4)
    plain = _csv(tmp_path / "plain.csv", start, [40.0] * 24)
    assert load_price_file(plain)[0].currency == "currency"
    assert load_price_file(plain, currency="GBP")[0].currency == "GBP"
    lines = ["timestamp,price,currency"] + [f"{(start + timedelta(hours=h)).isoformat()},40,USD" for h in range(24)]
    (tmp_path / "usd.csv").write_text("\n".join(lines) + "\n")
    assert load_price_file(tmp_path / "usd.csv")[0].currency == "USD"
    lines[5] = lines[5].replace("USD", "EUR")
    (tmp_path / "mixed.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(PriceFileError, match=r"line 6.*one currency per file"):
        load_price_file(tmp_path / "mixed.csv")


def test_ctrl_c_swallowed_inside_a_solve_stops_the_run_and_stores_no_failed_cell(tmp_path, registered):
    registered("swallower", "fixture_controllers:InterruptSwallower")
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (ControllerSpec("swallower"),), scenarios=("epex3",), bound=None)
    summary = run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    assert summary.interrupted
    assert summary.failed == 0 and store.cells("t").empty  # the interrupted day is not a failed cell
    from benchmark.episode import STOP_REQUESTED

    assert not STOP_REQUESTED.is_set()  # later episodes in this process play normally


def test_an_episode_stops_within_one_step_once_a_stop_is_requested(monkeypatch):
    from benchmark.controller import ControllerConfig, make_controller
    from benchmark.episode import STOP_REQUESTED, run_episode

    day = get_set("epex3")[0]
    controller = make_controller(ControllerConfig("steady_state", PlantParameters()))
    monkeypatch.setattr(STOP_REQUESTED, "is_set", lambda: True)
    with pytest.raises(KeyboardInterrupt):
        run_episode(controller, day, PlantParameters())


def test_a_day_of_zero_prices_is_skipped_with_its_reason(tmp_path):
    from benchmark.scenarios import read_price_file

    path = _csv(tmp_path / "zeros.csv", datetime(2024, 3, 4), [0.0] * 24 + [30.0] * 24)
    loaded = read_price_file(path)
    assert [s.day.isoformat() for s in loaded.scenarios] == ["2024-03-05"]
    assert "2024-03-04 (every price is 0)" in loaded.note


def _run_cli(*argv: str) -> int:
    from benchmark.cli import main

    return main(list(argv))


def test_a_corrected_day_replaces_its_older_cell_in_show_export_and_the_report(tmp_path, capsys):
    from reports.data import load_run

    start = datetime(2024, 3, 4)
    prices = [50.0 + 40.0 * (h > 16) for h in range(24)]
    first = _csv(tmp_path / "v1" / "prices.csv", start, prices)
    corrected = _csv(tmp_path / "v2" / "prices.csv", start, [p + 30.0 * (h == 18) for h, p in enumerate(prices)])
    store = str(tmp_path / "s.db")
    for path in (first, corrected):  # one day name, two contents, one run id
        assert _run_cli("run", "--controller", "steady_state", "--prices", path, "--no-bound", "--executor",
                        "inline", "--store", store, "--run-id", "fix") == 0
    capsys.readouterr()
    assert _run_cli("show", "fix", "--store", store) == 0
    out = capsys.readouterr().out
    assert "run fix: 1 cells" in out
    assert re.search(r"note: day prices/2024-03-04 changed content .* replaced the older in 1 cell", out)
    newer = load_price_file_cost(corrected)
    assert _run_cli("export", "fix", "--csv", str(tmp_path / "out"), "--store", store) == 0
    kpis = pd.read_csv(tmp_path / "out" / "kpis.csv")
    assert len(kpis) == 1 and kpis["cost"].iloc[0] == pytest.approx(newer)
    table = load_run(store, "fix").table  # what the report reads
    assert len(table) == 1 and table["cost"].iloc[0] == pytest.approx(newer)


def load_price_file_cost(path: str) -> float:
    """The steady state's cost of a one-day price file, computed directly."""
    from benchmark.cells import execute_cell
    from benchmark.scenarios import load_price_file

    day = load_price_file(path, "prices")[0]
    cell = Cell("steady_state", {}, day, 0, PlantParameters(), "", None, target=controller_target("steady_state"))
    return float(execute_cell(cell).kpis["cost"])


def test_show_lists_the_failed_cells_of_a_run(tmp_path, capsys, registered):
    registered("raiser", "fixture_controllers:Raiser")
    store = str(tmp_path / "s.db")
    day = get_set("epex3")[0].name
    assert _run_cli("run", "--controller", "steady_state,raiser", "--scenarios", day, "--no-bound", "--executor",
                    "inline", "--store", store, "--run-id", "r") == 1
    capsys.readouterr()
    assert _run_cli("show", "r", "--store", store) == 0
    captured = capsys.readouterr()
    assert f"failed: raiser {day} seed 0: " in captured.out and "blew up on purpose" in captured.out
    assert "error" not in captured.err


DAY = "epex_da/2023-07-15"


def _toml(tmp_path, text: str) -> str:
    path = tmp_path / "exp.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("toml", "argv", "message"),
    [
        ('[controllers.lmpc]\npreview = "false"\n', [],
         "controller lmpc: lmpc controller option preview = 'false': expected bool"),
        ('name = ""\n[controllers.steady_state]\n', [], "name (its run id by default) must be a non-empty string"),
        ('name = ["a", "b"]\n[controllers.steady_state]\n', [], "must be a non-empty string, got ['a', 'b']"),
        ("[controllers.steady_state]\n", ["--controller", "lmpc,lmpc,lmpc"], "['lmpc'] named more than once"),
        ('[register]\nghost = "no_such_module_anywhere:Ghost"\n[controllers.steady_state]\n', ["--all", "--dry-run"],
         "controller ghost: its target 'no_such_module_anywhere:Ghost' cannot be imported: ModuleNotFoundError"),
        ('[register]\nghost = "no_such_module_anywhere:Ghost"\n[controllers.steady_state]\n', ["--all"],
         "controller ghost: its target"),
        ('[register]\nmine = "m:A:extra"\n', [], "must look like 'module:attribute' (one colon), got 'm:A:extra'"),
        ('[training]\nalgo = "NOPE"\n[controllers.rl_lmpc]\n', [],
         "[training] of rl_lmpc: unknown RL algorithm 'NOPE'"),
        ('[training]\nbound = "false"\n[controllers.rl_lmpc]\n', [],
         "[training] option bound = 'false': expected bool"),
        ("[training]\nsteps = 300\n[controllers.rl_lmpc]\n", [],
         "steps = 300 is not above TD3's learning_starts = 1000"),
        ('[training]\nsteps = 500\nalgo = "PPO"\n[controllers.direct_rl]\n', [],
         "steps = 500 is below PPO's rollout of n_steps = 2048"),
        ('[training]\nalgo_kwargs = { learnin_rate = 1e-3 }\n[controllers.direct_rl]\n', [],
         "TD3 takes no argument(s) ['learnin_rate']"),
    ],
)
def test_bad_input_stops_the_run_before_any_cell_and_leaves_no_store(toml, argv, message, tmp_path, capsys):
    experiment = _toml(tmp_path, f'scenarios = ["{DAY}"]\nbound = {{ controller = "none" }}\n{toml}')
    store = tmp_path / "new" / "s.db"
    assert _run_cli("run", "--experiment", experiment, *argv, "--store", str(store)) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("error: ") and "Traceback" not in err
    assert not store.exists()  # a configuration error creates no store file


def test_price_paths_that_are_pipes_are_explained_and_commas_in_paths_work(tmp_path, capsys):
    fifo = tmp_path / "prices.fifo"
    os.mkfifo(fifo)
    store = str(tmp_path / "s.db")
    assert _run_cli("run", "--controller", "steady_state", "--prices", str(fifo), "--no-bound", "--store",
                    store) == 2
    assert "is not a regular file (a pipe, a device or a directory)" in capsys.readouterr().err
    comma = _csv(tmp_path / "my,prices.csv", datetime(2024, 3, 4), [40.0 + h for h in range(24)])
    assert _run_cli("run", "--controller", "steady_state", "--scenarios", comma, "--no-bound", "--executor",
                    "inline", "--store", store, "--run-id", "c") == 0


def test_a_day_priced_per_kwh_gets_a_note(tmp_path):
    from benchmark.scenarios import PriceFileWarning, load_price_file

    path = _csv(tmp_path / "kwh.csv", datetime(2024, 3, 4), [0.05 + 0.01 * h for h in range(24)])
    with pytest.warns(PriceFileWarning, match=r"within ±2: prices are read per MWh; if these are per kWh"):
        load_price_file(path)


def test_outputs_that_cannot_be_written_fail_before_the_work(tmp_path, capsys):
    store = tmp_path / "s.db"
    experiment = Experiment("t", (ControllerSpec("steady_state"),), scenarios=(DAY,), bound=None)
    run_experiment(experiment, Store(store), "t", executor_spec="inline", progress=False)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for argv in (["report", "t", "--out", str(blocker / "out")], ["export", "t", "--csv", str(blocker / "out")]):
        started = time.perf_counter()
        assert _run_cli(*argv, "--store", str(store)) == 2
        assert f"cannot write into {blocker / 'out'}" in capsys.readouterr().err
        assert time.perf_counter() - started < 5  # no notebook was run first
    assert _run_cli("run", "--controller", "steady_state", "--dry-run", "--store", str(tmp_path)) == 2
    assert "is a directory" in capsys.readouterr().err


def test_learning_curves_are_stored_as_valid_json_and_exported_in_the_documented_order(tmp_path):
    import sqlite3

    from stored import write_training

    store = Store(tmp_path / "s.db")
    curve = pd.DataFrame({"timesteps": [0, 100], "eval_capture_pct": [float("nan"), 3.0],
                          "eval_return": [-1.0, float("inf")], "never": [float("nan")] * 2})
    write_training(store, "r", "direct_rl", 0, curve)
    with sqlite3.connect(store.path) as con:
        assert con.execute("SELECT json_valid(curve) FROM trainings").fetchone() == (1,)
    curves = store.learning_curves("r")
    assert list(curves.columns[:4]) == ["controller", "seed", "timesteps", "eval_return"]
    assert curves["never"].dtype == float and curves["eval_capture_pct"].isna().tolist() == [True, False]


def test_a_store_from_before_cells_were_replaced_is_read_without_writing(tmp_path, capsys):
    """A store an older version wrote lacks the table of replaced cells; reading it (show) must not need it."""
    import sqlite3

    path = tmp_path / "old.db"
    Store(path).ensure_run("old", {})
    with sqlite3.connect(path) as con:
        con.execute("DROP TABLE run_superseded")
    assert Store(path, read_only=True).changed_days("old").empty
    assert _run_cli("show", "old", "--store", str(path)) == 0
    assert "error" not in capsys.readouterr().err
