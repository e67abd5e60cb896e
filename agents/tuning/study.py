"""The studies, beside the result store, and `tune`, which runs one on the suite's executors.

- **Objective**: the trial's best validation capture, the checkpoint the suite's selection ships
  (`agents.training`), so the tuned value is what a run's training of those settings would deliver on the
  validation days. The final capture is recorded beside it.
- **Seeds**: trial n trains with seed ``TRAINING_SEED + n``, a new seed per trial, so the search ranks settings
  across the seed-to-seed spread (RL captures vary by tens of points between seeds: docs/findings.md) instead of
  fitting one seed's luck, and never with a run's seeds 0–4, so a tuned setting retrained in a run is a fresh draw.
  The best value is still a maximum over noisy trials: retrain the best settings on several seeds before quoting
  it. TPE is seeded per trial (``SAMPLER_SEED`` + trial number), so a study is repeatable on one worker and a
  resumed one does not draw its first trials' values again.
- **Records**: per trial its seed, training wall time, steps, best and final capture, and a failure's message
  (a failed trial counts towards the budget and the study goes on); Ctrl-C keeps the finished trials (each told
  when it arrived) and fails the ones in flight without an error: interrupted, they do not count.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import optuna
from optuna.distributions import distribution_to_json
from optuna.samplers import TPESampler
from optuna.trial import FrozenTrial, TrialState

from agents.training import TrainingResult, validation_scenarios
from agents.tuning.references import ensure_references, run_references
from agents.tuning.space import Variant
from agents.tuning.trials import CompletedTrial, MedianRule, TrialOutcome, TrialTask, failed_outcome, run_trial
from benchmark.executors import (
    InlineExecutor,
    TimeLimits,
    make_executor,
    signals_stop_the_run,
    stop_if_requested,
    wait_any,
)
from benchmark.sandbox import SandboxPool, failure_reason
from benchmark.scenarios import Scenario
from benchmark.training import ValidationReference

TRAINING_SEED = 1_000  # trial n trains with seed TRAINING_SEED + n: apart from a run's seeds 0, 1, ...
SAMPLER_SEED = 0
DEFAULT_EVAL_EVERY = 1_000
POLL_S = 5.0


def storage_path(store_path: str | Path) -> Path:
    """The studies' database beside the result store: ``results/benchmark.db`` → ``results/benchmark-tune.db``."""
    store = Path(store_path)
    return store.with_name(f"{store.stem}-tune.db")


def open_storage(store_path: str | Path, create: bool = True) -> optuna.storages.RDBStorage:
    path = storage_path(store_path)
    if not create and not path.is_file():
        raise ValueError(f"no tuning studies at {path}: run `python -m benchmark tune --agent NAME --trials N` "
                         "first, or give --store PATH")
    path.parent.mkdir(parents=True, exist_ok=True)
    # SQLite's default 5 s wait is short for a tell while `tune --show` reads.
    return optuna.storages.RDBStorage(f"sqlite:///{path}", engine_kwargs={"connect_args": {"timeout": 60}})


def study_record(variant: Variant, eval_every: int, days: Sequence[Scenario], rule: MedianRule) -> dict[str, Any]:
    """What a study's trials must share to be compared (kept in the study's attributes, checked on every resume)."""
    return {
        "variant": variant.record(),
        "eval_every": eval_every,
        "validation_days": [[d.name, d.content_hash] for d in days],
        "search_space": {k: distribution_to_json(v) for k, v in sorted(variant.space.items())},
        "pruner": {"median": asdict(rule)},
        "sampler": {"tpe_seed": SAMPLER_SEED},
        "training_seed": TRAINING_SEED,
    }


def _record_or_check(study: optuna.Study, record: Mapping[str, Any], path: Path) -> None:
    stored = study.user_attrs
    if not any(key in stored for key in record):
        for key, value in record.items():
            study.set_user_attr(key, value)
        return
    changed = sorted(key for key, value in record.items()
                     if json.dumps(stored.get(key), sort_keys=True) != json.dumps(value, sort_keys=True))
    if changed:
        raise ValueError(f"study {study.study_name!r} in {path} was started with another {', '.join(changed)}: its "
                         "trials would not compare with new ones; tune into another --store, or delete the study "
                         f"(optuna delete-study --storage sqlite:///{path} --study-name '{study.study_name}')")


def counts(trial: FrozenTrial) -> bool:
    """Whether a trial uses up the budget: every finished one, failures too (a variant that fails has used its
    trials), but not one interrupted or abandoned (failed without an error of its own)."""
    if trial.state in (TrialState.COMPLETE, TrialState.PRUNED):
        return True
    return trial.state == TrialState.FAIL and "error" in trial.user_attrs


def _close_abandoned(study: optuna.Study, log: Callable[[str], None]) -> None:
    """Trials left running by a ``tune`` process that is gone (killed): failed without an error, so not counted.
    (One ``tune`` process owns a study: a trial running now is no other process's.)"""
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(trial.number, state=TrialState.FAIL)
        log(f"trial {trial.number}: left running by a tune process that stopped; not counted")


def _ask(study: optuna.Study, variant: Variant, eval_every: int, days: Sequence[Scenario],
         references: Sequence[ValidationReference], rule: MedianRule) -> tuple[optuna.Trial, TrialTask]:
    # A sampler seeded by the trial's number: one seeded once would, in a resumed process, draw the first trials'
    # values again.
    study.sampler = TPESampler(seed=SAMPLER_SEED + len(study.get_trials(deepcopy=False)))
    trial = study.ask(fixed_distributions=variant.space)
    seed = TRAINING_SEED + trial.number
    trial.set_user_attr("seed", seed)
    completed = tuple(CompletedTrial(float(t.value), tuple(sorted(t.intermediate_values.items())))
                      for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    return trial, TrialTask(trial.number, variant, dict(trial.params), seed, eval_every, tuple(days),
                            tuple(references), rule, completed)


def _tell(study: optuna.Study, trial: optuna.Trial, outcome: TrialOutcome) -> TrialState:
    for step, value in outcome.intermediate:
        trial.report(value, step)
    attrs = {"wall_time_s": outcome.wall_time_s, "timesteps": outcome.timesteps,
             "best_timesteps": outcome.best_timesteps, "final_capture_pct": outcome.final_capture_pct}
    for key, value in attrs.items():
        trial.set_user_attr(key, value if math.isfinite(value) else None)
    error = outcome.error
    if error is None and not outcome.pruned and not math.isfinite(outcome.value):
        error = f"the validation capture is not a number ({outcome.value})"
    if error is not None:
        trial.set_user_attr("error", error)
        study.tell(trial, state=TrialState.FAIL)
        return TrialState.FAIL
    if outcome.pruned:
        study.tell(trial, state=TrialState.PRUNED)
        return TrialState.PRUNED
    study.tell(trial, outcome.value)
    return TrialState.COMPLETE


def _trial_line(outcome: TrialOutcome, state: TrialState, attrs: Mapping[str, Any]) -> str:
    name = f"trial {outcome.number} (seed {attrs['seed']})"
    if state == TrialState.FAIL:
        return f"{name} failed: {attrs['error']}"
    verdict = f"pruned at step {outcome.timesteps}" if state == TrialState.PRUNED else "complete"
    return (f"{name} {verdict}: best validation capture {outcome.value:.1f} % at step {outcome.best_timesteps}, "
            f"final {outcome.final_capture_pct:.1f} %, {outcome.wall_time_s / 60:.1f} min")


def _slots(executor: Any) -> int:
    """Trials in flight: one per worker, so every trial is asked for with the most results the study can have."""
    if isinstance(executor, InlineExecutor):
        return 1
    if isinstance(executor, SandboxPool):
        return executor.workers
    return max(1, sum(executor.nthreads().values()))  # a Dask cluster, as it is now


@dataclass(frozen=True)
class TuneSummary:
    study: str
    counted: int  # trials of the study that use up the budget
    told: int  # of them, finished by this call
    failed: int  # of those, failed
    interrupted: bool


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def tune(variant: Variant, trials: int, store_path: str | Path, executor: str = "local",
         jobs: int = 2, eval_every: int = DEFAULT_EVAL_EVERY, *,
         train_fn: Callable[..., TrainingResult] | None = None,
         compute_references: Callable[[Sequence[Scenario]], None] | None = None,
         log: Callable[[str], None] = _stderr) -> TuneSummary:
    """Run ``variant``'s study until ``trials`` trials count (module docstring), on ``executor`` ('local' with
    ``jobs`` workers, 'inline' or 'dask://HOST:PORT'). ``train_fn`` replaces `agents.training.train`;
    ``compute_references`` replaces the run that computes missing validation references."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # this function says what happens, once
    if eval_every < 1:
        raise ValueError(f"eval_every must be >= 1, got {eval_every}")
    days = validation_scenarios()
    compute = compute_references or partial(run_references, store_path=store_path, executor=executor, jobs=jobs)
    references = ensure_references(store_path, days, compute, log)
    rule = MedianRule()
    storage = open_storage(store_path)
    study = optuna.create_study(study_name=variant.study_name, storage=storage, direction="maximize",
                                pruner=rule.pruner(), load_if_exists=True)
    _record_or_check(study, study_record(variant, eval_every, days, rule), storage_path(store_path))
    study.set_user_attr("trials", trials)
    _close_abandoned(study, log)
    fn = run_trial if train_fn is None else partial(run_trial, train_fn=train_fn)
    # A trial may take what a training of its budget may (`TimeLimits`), however short a play cell's limit is.
    defaults = TimeLimits()
    limits = TimeLimits(cell_s=max(defaults.cell_s or 0.0, (defaults.training_s_per_step or 0.0) * variant.steps))
    pending: dict[Future, optuna.Trial] = {}
    told = failed = 0
    interrupted = False
    try:
        with signals_stop_the_run(), make_executor(executor, jobs, limits) as pool:
            try:
                while True:
                    counted = sum(counts(t) for t in study.get_trials(deepcopy=False))
                    while len(pending) < _slots(pool) and counted + len(pending) < trials:
                        trial, task = _ask(study, variant, eval_every, days, references, rule)
                        pending[pool.submit(fn, task)] = trial
                    if not pending:
                        break
                    done, _ = wait_any(set(pending), POLL_S)
                    for future in done:
                        try:
                            outcome = future.result()
                        except KeyboardInterrupt:
                            raise
                        except (Exception, SystemExit) as err:
                            outcome = failed_outcome(pending[future].number, failure_reason(err))
                        stop_if_requested()  # a trial whose solver swallowed Ctrl-C is not a failed one
                        trial = pending.pop(future)
                        state = _tell(study, trial, outcome)
                        told, failed = told + 1, failed + (state == TrialState.FAIL)
                        log(_trial_line(outcome, state, trial.user_attrs))
            except KeyboardInterrupt:
                for trial in pending.values():
                    study.tell(trial, state=TrialState.FAIL)  # without an error: not counted
                raise
    except KeyboardInterrupt:
        interrupted = True
    counted = sum(counts(t) for t in study.get_trials(deepcopy=False))
    return TuneSummary(variant.study_name, counted, told, failed, interrupted)
