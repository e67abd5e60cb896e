"""Command line: run, list, show, export, import, plant, train, tune, report."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sqlite3
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from benchmark.controller import (
    BUILT_IN_CONTROLLERS,
    available_controller_names,
    check_importable,
    controller_names,
    load_target,
    trained_controller_names,
)
from benchmark.executors import TimeLimits
from benchmark.experiment import ControllerSpec, Experiment, load_experiment
from benchmark.store import DEFAULT_STORE, Store

if TYPE_CHECKING:
    from benchmark.runner import RunSummary

# Commands that live in packages `benchmark` must not import statically (dependencies point one way).
_REPORT = "reports.build:build_report"
_EXECUTOR_HELP = ("'local' (sandboxed worker processes: a cell that crashes, exits or runs out of time fails "
                  "alone), 'inline' (in this process, to debug) or 'dask://HOST:PORT'")
_README = "reports.readme:update_readme"
_TUNING = "agents.tuning"


def _int_list(text: str) -> list[int]:
    try:
        return [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from err


def _seed_list(text: str) -> list[int]:
    seeds = _int_list(text)
    if not seeds or any(v < 0 for v in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct integers >= 0, e.g. 0,1,2, got {text!r}")
    return seeds


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from err
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}") from err
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}")
    return value


def _run_name(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("a run id must not be empty")
    return text


def _jobs(requested: int) -> int:
    """Worker processes: at most one per core (more only fight over the cores), said when capped."""
    cores = os.cpu_count() or 1
    if requested > cores:
        print(f"--jobs {requested}: using {cores}, the number of cores here", file=sys.stderr)
        return cores
    return requested


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}: {err}") from err
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object such as '{{\"action\": \"levels\"}}', got {text!r}")
    return value


def _names(values: Sequence[str] | None) -> list[str]:
    return [n for v in values or () for n in v.split(",") if n]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmark", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    def store_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--store", default=str(DEFAULT_STORE), help=f"result database (default {DEFAULT_STORE})")

    def command(name: str, help_text: str, *examples: str) -> argparse.ArgumentParser:
        epilog = "examples:\n" + "\n".join(f"  python -m benchmark {e}" for e in examples)
        return sub.add_parser(name, help=help_text, description=help_text, epilog=epilog,
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    run = command("run", "play controllers on scenarios and store the scored cells",
                  "run --all", "run --controller enmpc,lmpc --scenarios volatile --run-id mine",
                  "run --experiment full --jobs 2")
    run.add_argument("--all", action="store_true",
                     help="every registered controller (configured as the experiment file says) on its sets")
    run.add_argument("--experiment", help="TOML file or bundled profile (default, full, smoke, seed); given alone, "
                                          "runs that file's controllers (default: the default profile)")
    run.add_argument("--controller", action="append", help="controller name(s), comma-separated or repeated")
    run.add_argument("--scenarios", action="append", help="scenario set name(s) or price CSV file(s)")
    run.add_argument("--prices", action="append", help="a price CSV (timestamp,price): every complete day")
    run.add_argument("--seeds", type=_seed_list, help="comma-separated seeds, e.g. 0,1,2")
    run.add_argument("--jobs", type=_positive_int, default=2,
                     help="worker processes of the local pool (at most one per core)")
    run.add_argument("--executor", default="local", help=_EXECUTOR_HELP)
    run.add_argument("--cell-timeout", type=_seconds, default=TimeLimits().cell_s, metavar="SECONDS",
                     help=f"stop and fail a cell that runs longer (local pool; default {TimeLimits().cell_s:g}, "
                          "0 = no limit)")
    run.add_argument("--run-id", type=_run_name, help="run name; running again with the same id resumes and adds cells")
    run.add_argument("--no-train", action="store_true",
                     help="do not train policies not yet trained (their play cells wait for a later run)")
    run.add_argument("--dry-run", action="store_true",
                     help="print the plan (cells and trainings by phase, cached or to do, a time estimate) and exit")
    run.add_argument("--no-bound", action="store_true",
                     help="skip the eNMPC perfect-information bound (capture and gap stay empty)")
    store_arg(run)

    def wide_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--wide", action="store_true", help="every column, unwrapped (default: fit 120 columns)")

    lst = command("list", "list controllers, scenario sets or stored runs", "list scenarios", "list runs")
    lst.add_argument("what", choices=("controllers", "scenarios", "runs"), help="what to list")
    wide_arg(lst)
    store_arg(lst)

    show = command("show", "KPI table of a run in the terminal", "show", "show default --wide")
    show.add_argument("run", nargs="?", help="run id (default: the latest run with cells)")
    wide_arg(show)
    store_arg(show)

    export = command("export", "write kpis, trajectories and learning curves of a run, or its trained policies",
                     "export default --csv out/", "export default --parquet out/",
                     "export default --policies policies/")
    export.add_argument("run", help="run id")
    group = export.add_mutually_exclusive_group(required=True)
    group.add_argument("--csv", metavar="DIR", help="write CSV files into DIR")
    group.add_argument("--parquet", metavar="DIR", help="write Parquet files into DIR")
    group.add_argument("--policies", metavar="DIR",
                       help="write the run's trained policies into DIR, one .zip per training, for `import` elsewhere")
    store_arg(export)

    imports = command("import", "add exported policies to a store, so that `run` there plays them instead of "
                                "training them", "import policies/", "import policies/ --store other.db")
    imports.add_argument("paths", nargs="+", metavar="PATH",
                         help="a directory of policy exports (its *.zip files) or an export file")
    store_arg(imports)

    plant = command("plant", "nominal and economic steady states and the input-box corners", "plant",
                    "plant --json")
    plant.add_argument("--json", action="store_true", help="one JSON object {nominal, economic, corners}")

    train = command("train", "train RL agents and store curves and best policies",
                    "train --agent rl_lmpc --seeds 5 --run-id default",
                    "train --agent direct_rl --experiment seed --run-id seed")
    train.add_argument("--agent", required=True, choices=trained_controller_names(), help="which agent to train")
    train.add_argument("--experiment", default="default",
                       help="TOML file or bundled profile whose [training] table is used (default: default)")
    train.add_argument("--algo", help="any stable-baselines3 algorithm name (default: the experiment's, TD3)")
    train.add_argument("--steps", type=int, help="training steps (default: the experiment's, 10000)")
    train.add_argument("--seeds", type=_positive_int, default=1, help="number of seeds: 0..K-1")
    train.add_argument("--eval-every", type=int, help="steps between validations (default: the experiment's)")
    train.add_argument("--run-id", type=_run_name, default="default",
                       help="run the policies belong to (default: default)")
    train.add_argument("--jobs", type=_positive_int, default=2, help="seeds trained in parallel processes")
    train.add_argument("--executor", default="local", help=_EXECUTOR_HELP)
    store_arg(train)

    tune = command("tune", "tune an RL agent's hyperparameters on the validation days (Optuna: TPE, median pruning)",
                   "tune --agent rl_lmpc --trials 50 --steps 10000",
                   "tune --agent rl_lmpc --algo QRDQN --env '{\"action\": \"levels\", \"levels\": 5}' --trials 50",
                   "tune --show", "tune --show --agent rl_lmpc")
    tune.add_argument("--agent", help="the trained agent: direct_rl or rl_lmpc (required, except with --show alone)")
    tune.add_argument("--algo", help="a stable-baselines3 algorithm name (default TD3)")
    tune.add_argument("--env", type=_json_object, default="{}", help="env options as a JSON object (default {})")
    tune.add_argument("--steps", type=_positive_int, default=10_000, help="training steps of a trial (default 10000)")
    tune.add_argument("--trials", type=_positive_int,
                      help="the study's trial budget; running again continues the study up to it")
    tune.add_argument("--eval-every", type=_positive_int, default=1_000,
                      help="steps between validations, the pruning's steps (default 1000)")
    tune.add_argument("--show", action="store_true",
                      help="print the studies (with --agent: that variant's trials, best parameters and budget)")
    tune.add_argument("--jobs", type=_positive_int, default=2, help="trials trained in parallel processes")
    tune.add_argument("--executor", default="local", help=_EXECUTOR_HELP)
    store_arg(tune)

    report = command("report", "generate the HTML report of a run", "report default", "report default --readme")
    report.add_argument("run", nargs="?", help="run id (default: the latest)")
    report.add_argument("--out", help="output directory (default reports/out/<run>)")
    report.add_argument("--readme", action="store_true", help="also rewrite README.md's headline table and figure")
    store_arg(report)
    return parser


def _experiment_from_args(args: argparse.Namespace) -> Experiment:
    experiment = load_experiment(args.experiment or "default")
    controllers = _names(args.controller)
    if args.experiment and not args.all and not controllers:
        controllers = [spec.name for spec in experiment.controllers]  # the file's own controllers
    if not args.all and not controllers:
        raise ValueError("say which controllers: --all, --controller NAME[,NAME...], or --experiment FILE for that "
                         "file's controllers")
    if args.all and not controllers:
        # Every registered controller, as the profile configures it (or with defaults when it does not); a
        # built-in whose optional packages are missing is left out with a word, a user's that fails is an error.
        available = set(available_controller_names())
        controllers = [c for c in controller_names() if c in available or c not in BUILT_IN_CONTROLLERS]
        for name in sorted(set(controller_names()) - set(controllers)):
            print(f"note: --all leaves out {name}: it is not installed here (`list controllers`)", file=sys.stderr)
    unknown = [c for c in controllers if c not in controller_names()]
    if unknown:
        raise ValueError(f"unknown controller {unknown[0]!r}; valid names: {', '.join(controller_names())}")
    twice = sorted({c for c in controllers if controllers.count(c) > 1})
    if twice:
        raise ValueError(f"controller(s) {twice} named more than once in --controller")
    for name in controllers:
        check_importable(name)
    # A path that exists is one scenario entry even with a comma in its name.
    scenarios = [n for v in args.scenarios or () for n in ([v] if Path(v).exists() else _names([v]))]
    scenarios += list(args.prices or [])
    return experiment.with_overrides(controllers, scenarios or None, args.seeds, no_bound=args.no_bound)


def cmd_run(args: argparse.Namespace) -> int:
    from benchmark.runner import run_experiment

    experiment = _experiment_from_args(args)
    run_id = args.run_id or experiment.name
    jobs = _jobs(args.jobs)
    if args.dry_run:
        _print_plan(experiment, args.store, run_id, jobs)
        return 0
    summary = _run_in_store(args.store, lambda store: run_experiment(
        experiment, store, run_id, jobs=jobs, executor_spec=args.executor, train=not args.no_train,
        limits=TimeLimits(cell_s=args.cell_timeout)))
    _print_summary(summary)
    if summary.interrupted:
        print(f"interrupted: run again with --run-id {run_id} to resume", file=sys.stderr)
    print(f"run: {run_id}")
    if summary.interrupted:
        return 130
    if summary.failed:
        print(f"{summary.failed} cell(s) failed: `python -m benchmark show {run_id}` lists them with their errors",
              file=sys.stderr)
        return 1
    return 0


def _run_in_store(path: str, run: Callable[[Store], RunSummary]) -> RunSummary:
    """``run`` on the store at ``path``; a store this call created is removed again if the run stopped before its
    first cell (a configuration error)."""
    existed = Path(path).exists()
    store = Store(path)
    try:
        return run(store)
    except BaseException:
        if not existed:
            store.remove_if_unused()
        raise


def _print_plan(experiment: Experiment, store_path: str, run_id: str, jobs: int) -> None:
    """The plan against the store as it is (read-only; an empty store where there is none yet; a directory or
    anything else that is not a store is named)."""
    from benchmark.plan import describe_plan, plan_run
    from benchmark.runner import check_plan

    with tempfile.TemporaryDirectory() as empty:
        store = Store(store_path, read_only=True) if Path(store_path).exists() else Store(Path(empty) / "empty.db")
        plan = plan_run(experiment, store, run_id)
        check_plan(plan, build=False)  # a bad option or a training that cannot run is no plan
        print(describe_plan(plan, store, jobs))


def _print_summary(summary: RunSummary) -> None:
    trained = (f"; {summary.trained} of {summary.trainings} trainings done now, {summary.training_failed} failed"
               if summary.trainings else "")
    print(f"{summary.finished} of {summary.total} cells ok, {summary.failed} failed, {summary.computed} computed now"
          f"{trained}", file=sys.stderr)
    for name, seconds in summary.phases:
        share = 100 * seconds / summary.wall_time_s if summary.wall_time_s > 0 else float("nan")
        print(f"phase {name}: {seconds:.1f} s, {share:.0f} % of the run's {summary.wall_time_s:.1f} s")
    if summary.peak_worker_rss_mb is not None:
        print(f"peak worker memory: {summary.peak_worker_rss_mb / 1024:.2f} GB")


def cmd_list(args: argparse.Namespace) -> int:
    if args.what == "controllers":
        available = set(available_controller_names())
        for name in controller_names():
            print(f"{name:14s} {'' if name in available else '(not installed)'}".rstrip())
    elif args.what == "scenarios":
        from benchmark.scenarios import list_sets, set_summary

        rows = [set_summary(name) for name in list_sets()]
        print(_format_frame(pd.DataFrame(rows), args.wide))
    else:
        print(_format_frame(Store(args.store, read_only=True).runs(), args.wide))
    return 0


# Printing resolution of KPI columns (a value below half of it prints as 0: a terminal deviation of −2.8e-08 % is
# round-off, not a deviation), by a part of the column's name, first match; seconds by their suffix only.
_RESOLUTION = (("_pct", 1e-3), ("_mol", 1e-2), ("_mwh", 1e-5), ("cost", 1e-4), ("_integral", 1e-6), ("_max", 1e-6),
               ("_corr", 1e-4))
_TEXT_WIDTH = 48


def _float_text(column: str):
    resolution = next((r for part, r in _RESOLUTION if part in column), 1e-6 if column.endswith("_s") else 0.0)

    def text(value: float) -> str:
        if pd.isna(value):
            return "NaN"
        return "0" if abs(value) < resolution / 2 else f"{value:.4g}"

    return text


def _format_frame(frame: pd.DataFrame, wide: bool = False) -> str:
    """A table for the terminal: 120 columns wide (wrapped) unless ``wide``; long texts shortened, times as ISO
    dates, numbers below their KPI's resolution as 0."""
    shown = frame.copy()
    for column in shown.columns:
        if column.endswith("_at") and pd.api.types.is_numeric_dtype(shown[column]):
            shown[column] = pd.to_datetime(shown[column], unit="s", utc=True).dt.strftime("%Y-%m-%d %H:%M:%S")
        elif not wide and (shown[column].dtype == object or pd.api.types.is_string_dtype(shown[column])):
            shown[column] = [v if not isinstance(v, str) or len(v) <= _TEXT_WIDTH else v[: _TEXT_WIDTH - 1] + "…"
                             for v in shown[column]]
    formatters = {c: _float_text(c) for c in shown.columns if pd.api.types.is_float_dtype(shown[c])}
    with pd.option_context("display.max_rows", 500, "display.max_columns", 500):
        return shown.to_string(index=False, formatters=formatters, line_width=None if wide else 120)


def _run_or_latest(store: Store, run: str | None) -> str:
    run_id = run or store.latest_run()
    if run_id is None:
        raise ValueError(f"no runs in {store.path}: run `python -m benchmark run --all` first")
    store.require_run(run_id)
    return run_id


_SHOW_CELL_COLUMNS = ["controller", "scenario", "seed", "status", "adjusted_cost", "savings_pct", "capture_pct",
                      "terminal_dev_pct", "solve_p50_s", "solver_failures", "suspicious"]
_SHOW_SUMMARY_COLUMNS = ["controller", "days", "cells", "failed_cells", "days_with_opportunity", "pooled_savings_pct",
                         "pooled_electricity_pct", "pooled_inventory_pct",
                         "capture_pct_iqm", "capture_pct_ci_low", "capture_pct_ci_high", "capture_pct_ci_note"]


def cmd_show(args: argparse.Namespace) -> int:
    from benchmark.metrics import aggregate
    from benchmark.tables import kpi_table

    store = Store(args.store, read_only=True)
    run_id = _run_or_latest(store, args.run)
    table = kpi_table(store, run_id)
    summary = aggregate(table)
    failed = table[table["status"] != "ok"]
    if not args.wide:
        shown, summary = table[_SHOW_CELL_COLUMNS], summary[[c for c in _SHOW_SUMMARY_COLUMNS if c in summary]]
    else:
        shown = table
    print(f"run {run_id}: {len(table)} cells")
    print(_format_frame(shown, args.wide))
    print()
    print(_format_frame(summary, args.wide))
    for _, row in failed.iterrows():
        print(f"failed: {row['controller']} {row['scenario']} seed {row['seed']}: {row['error']}")
    changed = store.changed_days(run_id)
    for scenario, rows in changed.groupby("scenario", sort=True):
        print(f"note: day {scenario} changed content (prices, demand or forecast) since an earlier cell of this "
              f"run; the newer result replaced the older in {len(rows)} cell(s) "
              f"({', '.join(sorted(set(rows['controller'])))})")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from benchmark.tables import export_run

    store = Store(args.store, read_only=True)
    store.require_run(args.run)
    if args.policies:
        from benchmark.policies import export_policies

        _writable_dir(args.policies)
        for path in export_policies(store, args.run, args.policies):
            print(path)
        return 0
    fmt, directory = ("csv", args.csv) if args.csv else ("parquet", args.parquet)
    _writable_dir(directory)
    for path in export_run(store, args.run, directory, fmt):
        print(path)
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from benchmark.identity import code_version
    from benchmark.policies import import_policies, other_code, policy_files, read_exports, trained_on_text

    trainings = read_exports(policy_files(args.paths))  # every file checked before the store is opened or made
    store = Store(args.store)
    added = set(import_policies(store, trainings))
    for t in trainings:
        state = "imported" if t.training_hash in added else "already there (the same policy):"
        print(f"{state} {t.controller} seed {t.seed} (training {t.training_hash}), {trained_on_text(t)}")
    print(f"{len(added)} imported into {store.path}, {len(trainings) - len(added)} there already")
    for code, git in other_code(trainings, code_version()).items():
        print(f"note: the policies of code version {code} (git {git}) are not of this checkout's ({code_version()}):"
              f" `run` here trains anew instead of playing them; check out {git} to replay them", file=sys.stderr)
    return 0


def cmd_plant(args: argparse.Namespace) -> int:
    from benchmark.plant import PlantParameters
    from benchmark.plant.overview import format_overview, plant_overview

    overview = plant_overview(PlantParameters())
    print(json.dumps(overview, indent=2) if args.json else format_overview(overview))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from benchmark.runner import run_experiment

    experiment = load_experiment(args.experiment)
    overrides = {"algo": args.algo, "steps": args.steps, "eval_every": args.eval_every}
    training = experiment.training.overridden({k: v for k, v in overrides.items() if v is not None})
    spec = next((s for s in experiment.controllers if s.name == args.agent), ControllerSpec(args.agent))
    experiment = replace(experiment, controllers=(replace(spec, seeds=tuple(range(args.seeds))),), training=training)
    summary = _run_in_store(args.store, lambda store: run_experiment(
        experiment, store, args.run_id, jobs=_jobs(args.jobs), executor_spec=args.executor, play=False))
    _print_summary(summary)
    print(f"run: {args.run_id}")
    if summary.interrupted:
        return 130
    return 1 if summary.training_failed else 0


def cmd_tune(args: argparse.Namespace) -> int:
    tuning = importlib.import_module(_TUNING)
    variant = tuning.Variant.of(args.agent, args.algo, args.env, args.steps) if args.agent else None
    if args.show:
        print(tuning.show(args.store, variant))
        return 0
    if variant is None or args.trials is None:
        raise ValueError("say what to tune: --agent NAME --trials N (and --algo, --env, --steps), or --show")
    summary = tuning.tune(variant, args.trials, args.store, args.executor, _jobs(args.jobs), args.eval_every)
    print(f"{summary.told} trial(s) finished now, {summary.counted} of {args.trials} in the study", file=sys.stderr)
    if summary.interrupted:
        print("interrupted: run the same command again to continue the study", file=sys.stderr)
    if summary.failed:
        print(f"{summary.failed} trial(s) failed: `python -m benchmark tune --show` with the same --agent, --algo, "
              "--env and --steps lists them with their errors", file=sys.stderr)
    print(f"study: {summary.study}")
    if summary.interrupted:
        return 130
    return 1 if summary.failed else 0


def _writable_dir(path: str | Path) -> None:
    """Make ``path`` (a directory) or fail now, naming it, if files cannot be written there: before the work."""
    directory = Path(path)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as err:
        raise OSError(f"cannot write into {directory}: {err.strerror or err}; choose another directory") from err


def cmd_report(args: argparse.Namespace) -> int:
    store = Store(args.store, read_only=True)
    run_id = _run_or_latest(store, args.run)
    if args.out:
        _writable_dir(args.out)
    path = load_target(_REPORT)(store_path=str(store.path), run_id=run_id, out_dir=args.out)
    if args.readme:
        root = Path(__file__).resolve().parent.parent
        load_target(_README)(str(store.path), run_id, Path(path).parent, root / "README.md", root / "docs")
    print(path)
    return 0


COMMANDS = {"run": cmd_run, "list": cmd_list, "show": cmd_show, "export": cmd_export, "import": cmd_import,
            "plant": cmd_plant, "train": cmd_train, "tune": cmd_tune, "report": cmd_report}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except sqlite3.Error as err:  # a store damaged after it was opened
        print(f"error: result store {getattr(args, 'store', '')}: {err}", file=sys.stderr)
        return 2
    except (ValueError, KeyError, RuntimeError, OSError, ImportError) as err:
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"error: {message}", file=sys.stderr)
        return 2
