"""Command line: run, list, show, export, import, plant, train, tune, report."""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
from collections.abc import Sequence

from benchmark.commands import (
    cmd_export,
    cmd_import,
    cmd_list,
    cmd_plant,
    cmd_report,
    cmd_run,
    cmd_show,
    cmd_train,
    cmd_tune,
)
from benchmark.controller import trained_controller_names
from benchmark.executors import TimeLimits
from benchmark.experiment import bundled_profiles
from benchmark.store import DEFAULT_STORE

_EXECUTOR_HELP = ("'local' (sandboxed worker processes: a cell that crashes, exits or runs out of time fails "
                  "alone), 'inline' (in this process, to debug) or 'dask://HOST:PORT'")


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


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}: {err}") from err
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object such as '{{\"action\": \"levels\"}}', got {text!r}")
    return value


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
    run.add_argument("--experiment", help=f"TOML file or bundled profile ({', '.join(bundled_profiles())}); given "
                                          "alone, runs that file's controllers (default: the default profile)")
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
    tune.add_argument("--reward", type=_json_object, default="{}",
                      help="reward options as a JSON object (agents/rewards.py; default {}: the default reward)")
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
