"""A trial where it trains (a `TrialTask` for any executor, `run_trial` in the worker) and the median rule it
stops by.

- **Pruning** (`MedianRule`: Optuna's `MedianPruner` and its defaults): trials train on the suite's executor (a
  local pool or a Dask cluster, ask-and-tell, the study owned by the ``tune`` process), so the rule runs where
  the trial trains: the trial takes a snapshot of the completed trials' intermediate values when it is asked for,
  and its training stops at the first evaluation where its best capture so far is below their median there.
  Intermediate values are the best capture so far at each evaluation, keyed by the evaluation's multiple of
  ``eval_every`` (an on-policy rollout or a batched update may evaluate a few steps after it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import optuna
from optuna.pruners import MedianPruner
from optuna.samplers import RandomSampler
from optuna.trial import create_trial

from agents.training import TrainingResult, train
from agents.tuning.space import Variant, train_kwargs
from benchmark.scenarios import Scenario
from benchmark.stop import STOP_REQUESTED
from benchmark.training import ValidationReference

# --------------------------------------------------------------------------------------------- pruning


@dataclass(frozen=True)
class MedianRule:
    """Optuna's median rule with `MedianPruner`'s defaults; steps are environment steps."""

    n_startup_trials: int = 5
    n_warmup_steps: int = 0
    interval_steps: int = 1
    n_min_trials: int = 1

    def pruner(self) -> MedianPruner:
        return MedianPruner(**asdict(self))


@dataclass(frozen=True)
class CompletedTrial:
    """What the median rule reads of a completed trial: its value and its intermediate values by step."""

    value: float
    intermediate: tuple[tuple[int, float], ...]


class MedianStop:
    """A trial's ``should_stop`` for `agents.training.train`: the median rule on the completed trials of the
    trial's snapshot, asked by Optuna's own pruner in a study held in memory where the trial trains.

    Each evaluation reports the best score so far at its multiple of ``eval_every``; ``intermediate`` keeps
    what was reported, ``fired`` whether the rule said stop.
    """

    def __init__(self, rule: MedianRule, completed: Sequence[CompletedTrial], eval_every: int) -> None:
        self.study = optuna.create_study(direction="maximize", pruner=rule.pruner(), sampler=RandomSampler(0))
        for trial in completed:
            self.study.add_trial(create_trial(value=trial.value, intermediate_values=dict(trial.intermediate)))
        self.trial = self.study.ask()
        self.eval_every = eval_every
        self.best = -math.inf
        self.intermediate: dict[int, float] = {}
        self.fired = False

    def __call__(self, timesteps: int, score: float) -> bool:
        if score > self.best:  # False for NaN: a score that is not a number leaves the best as it was
            self.best = score
        if not math.isfinite(self.best):
            return False
        step = timesteps // self.eval_every * self.eval_every
        first = step not in self.intermediate
        self.intermediate[step] = self.best
        if first:  # a step is judged once (Optuna keeps a step's first report)
            self.trial.report(self.best, step)
            self.fired = self.trial.should_prune()
        return self.fired


# --------------------------------------------------------------------------------------------- trials


@dataclass(frozen=True)
class TrialTask:
    """One trial as a unit of work for any executor (picklable): the variant, the sampled ``params``, the training
    seed, the validation days with their references, and the median rule's snapshot."""

    number: int
    variant: Variant
    params: Mapping[str, Any]
    seed: int
    eval_every: int
    days: tuple[Scenario, ...]
    references: tuple[ValidationReference, ...]
    rule: MedianRule
    completed: tuple[CompletedTrial, ...]


@dataclass(frozen=True)
class TrialOutcome:
    """What a trial's worker hands back; ``error`` when the training failed (then the scores are NaN)."""

    number: int
    value: float  # best validation capture [%]
    final_capture_pct: float
    best_timesteps: int
    timesteps: int
    intermediate: tuple[tuple[int, float], ...]
    pruned: bool
    wall_time_s: float
    error: str | None = None


def run_trial(task: TrialTask, train_fn: Callable[..., TrainingResult] = train) -> TrialOutcome:
    """Train one trial; runs in a worker. A training error fails this trial only, with its message; Ctrl-C
    propagates, so a training cut short is never told as finished."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the in-memory study would announce itself
    stop = MedianStop(task.rule, task.completed, task.eval_every)
    variant = task.variant
    started = time.perf_counter()
    try:
        result = train_fn(variant.agent, variant.algo, variant.steps, task.seed, eval_scenarios=list(task.days),
                          eval_every=task.eval_every, references=list(task.references),
                          env_options=dict(variant.env), reward=dict(variant.reward) or None, progress=False,
                          should_stop=stop,
                          **train_kwargs(variant.algo, task.params))
    except Exception as err:
        return failed_outcome(task.number, f"{type(err).__name__}: {err}", time.perf_counter() - started,
                              tuple(stop.intermediate.items()))
    if result.interrupted or STOP_REQUESTED.is_set():
        raise KeyboardInterrupt
    return TrialOutcome(task.number, result.best_score, result.final_score, result.best_timesteps,
                        result.timesteps, tuple(stop.intermediate.items()),
                        pruned=stop.fired and result.timesteps < variant.steps, wall_time_s=result.wall_time_s)


def failed_outcome(number: int, error: str, wall_time_s: float = 0.0,
                   intermediate: tuple[tuple[int, float], ...] = ()) -> TrialOutcome:
    return TrialOutcome(number, math.nan, math.nan, 0, 0, intermediate, False, wall_time_s, error)
