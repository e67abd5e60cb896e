"""The sub-commands' handlers (`cmd_*`, dispatched by `benchmark.cli`): each does its command's work with the parsed
arguments and returns the exit code. The runner, plan, tuning, plant and table modules are imported inside the
handlers that need them, so that `show`, `list`, `export` and `import` load no solver, no torch and no scipy.stats."""

from __future__ import annotations

import argparse
import importlib
import json
import os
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
)
from benchmark.executors import TimeLimits
from benchmark.experiment import ControllerSpec, Experiment, load_experiment
from benchmark.store import Store

if TYPE_CHECKING:
    from benchmark.runner import RunSummary

# Commands that live in packages `benchmark` must not import statically (dependencies point one way).
_REPORT = "reports.build:build_report"
_README = "reports.readme:update_readme"
_TUNING = "agents.tuning"


def _jobs(requested: int) -> int:
    """Worker processes: at most one per core (more only fight over the cores), said when capped."""
    cores = os.cpu_count() or 1
    if requested > cores:
        print(f"--jobs {requested}: using {cores}, the number of cores here", file=sys.stderr)
        return cores
    return requested


def _names(values: Sequence[str] | None) -> list[str]:
    return [n for v in values or () for n in v.split(",") if n]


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
    variant = tuning.Variant.of(args.agent, args.algo, args.env, args.steps, args.reward) if args.agent else None
    if args.show:
        print(tuning.show(args.store, variant))
        return 0
    if variant is None or args.trials is None:
        raise ValueError("say what to tune: --agent NAME --trials N (and --algo, --env, --steps, --reward), or "
                         "--show")
    summary = tuning.tune(variant, args.trials, args.store, args.executor, _jobs(args.jobs), args.eval_every)
    print(f"{summary.told} trial(s) finished now, {summary.counted} of {args.trials} in the study", file=sys.stderr)
    if summary.interrupted:
        print("interrupted: run the same command again to continue the study", file=sys.stderr)
    if summary.failed:
        print(f"{summary.failed} trial(s) failed: `python -m benchmark tune --show` with the same --agent, --algo, "
              "--env, --steps and --reward lists them with their errors", file=sys.stderr)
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
