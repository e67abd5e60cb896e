"""Fair, recorded hyperparameter tuning of the RL agents: one Optuna study per variant, every variant with the same
trial budget, scored on the validation days only (never the test days), stored beside the result store.

``python -m benchmark tune --agent rl_lmpc --algo TD3 --env '{}' --steps 10000 --trials 50`` tunes one `Variant`
(a trained agent, an SB3 algorithm, env options and a step budget; the study's name encodes all four, so variants
never share a study). Running the same command again continues the study up to ``--trials`` trials; ``tune --show``
prints the studies, or one study's trials, values, best parameters and budget.

- **Search space** (`SEARCH_SPACES`): plain data, one per algorithm family (continuous off-policy, discrete
  Q-learning, PPO, A2C), Optuna distributions over the SB3 arguments of `agents.sb3`'s table; `train_kwargs` turns
  a trial's values into `agents.training.train` arguments (the network as ``net_arch``, the table's other policy
  arguments kept). Rollout lengths above the budget are left out, so a trial never trains past ``--steps``.
- **Objective**: the trial's best validation capture, the checkpoint the suite's selection ships
  (`agents.training`), so the tuned value is what a run's training of those settings would deliver on the
  validation days. The final capture is recorded beside it.
- **Seeds**: trial n trains with seed ``TRAINING_SEED + n``, a new seed per trial, so the search ranks settings
  across the seed-to-seed spread (RL captures vary by tens of points between seeds: docs/findings.md) instead of
  fitting one seed's luck, and never with a run's seeds 0–4, so a tuned setting retrained in a run is a fresh draw.
  The best value is still a maximum over noisy trials: retrain the best settings on several seeds before quoting
  it. TPE is seeded per trial (``SAMPLER_SEED`` + trial number), so a study is repeatable on one worker and a
  resumed one does not draw its first trials' values again.
- **Pruning** (`MedianRule`: Optuna's `MedianPruner` and its defaults): trials train on the suite's executor (a
  local pool or a Dask cluster, ask-and-tell, the study owned by the ``tune`` process), so the rule runs where
  the trial trains: the trial takes a snapshot of the completed trials' intermediate values when it is asked for,
  and its training stops at the first evaluation where its best capture so far is below their median there.
  Intermediate values are the best capture so far at each evaluation, keyed by the evaluation's multiple of
  ``eval_every`` (an on-policy rollout or a batched update may evaluate a few steps after it).
- **Records**: per trial its seed, training wall time, steps, best and final capture, and a failure's message
  (a failed trial counts towards the budget and the study goes on); Ctrl-C keeps the finished trials (each told
  when it arrived) and fails the ones in flight without an error: interrupted, they do not count.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import optuna
import pandas as pd
from optuna.distributions import (
    BaseDistribution,
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
    distribution_to_json,
)
from optuna.pruners import MedianPruner
from optuna.samplers import RandomSampler, TPESampler
from optuna.trial import FrozenTrial, TrialState, create_trial

from agents.actions import AGENTS
from agents.demonstrations import DemonstrationOptions
from agents.observations import EnvOptions
from agents.sb3 import DEFAULT_ALGO, algorithm_class, hyperparameters
from agents.training import TrainingResult, check_action_options, train, validation_scenarios
from benchmark import cli
from benchmark.executors import (
    InlineExecutor,
    TimeLimits,
    make_executor,
    signals_stop_the_run,
    stop_if_requested,
    wait_any,
)
from benchmark.experiment import BOUND_CONTROLLER, REFERENCE_CONTROLLER
from benchmark.sandbox import SandboxPool, failure_reason
from benchmark.scenarios import Scenario
from benchmark.stop import STOP_REQUESTED
from benchmark.training import MissingReferences, ValidationReference, stored_references

TRAINING_SEED = 1_000  # trial n trains with seed TRAINING_SEED + n: apart from a run's seeds 0, 1, ...
SAMPLER_SEED = 0
DEFAULT_STEPS = 10_000
DEFAULT_EVAL_EVERY = 1_000
REFERENCE_RUN = "validation-references"  # the run that computes missing validation references
POLL_S = 5.0

# --------------------------------------------------------------------------------------------- search spaces

NET_WIDTH, NET_DEPTH, NOISE_SIGMA = "net_width", "net_depth", "action_noise_sigma"  # not SB3 arguments themselves


@dataclass(frozen=True)
class SearchSpace:
    """An algorithm family's search: Optuna distributions by name, SB3 constructor arguments except ``net_width``
    and ``net_depth`` (the network) and ``action_noise_sigma`` (`agents.training.train`'s). ``one_update_per_step``:
    ``gradient_steps`` follows ``train_freq``, so batching the updates does not change how many there are, nor
    what a trial costs."""

    distributions: Mapping[str, BaseDistribution]
    one_update_per_step: bool = False


def _log_uniform(low: float, high: float) -> FloatDistribution:
    return FloatDistribution(low, high, log=True)


# γ: the discount the economic reward is shaped with, or the 0.99 direct RL did better with (agents/sb3.py).
_COMMON = {"gamma": CategoricalDistribution((0.99, 1.0)), NET_WIDTH: CategoricalDistribution((64, 128, 256, 400)),
           NET_DEPTH: IntDistribution(1, 3)}
_OFF_POLICY = {**_COMMON, "learning_rate": _log_uniform(1e-4, 3e-3),
               "batch_size": CategoricalDistribution((64, 128, 256, 512)),
               "train_freq": CategoricalDistribution((1, 4, 16))}
_TARGET = {"tau": _log_uniform(1e-3, 5e-2)}  # CrossQ has no target networks
_NOISE = {NOISE_SIGMA: FloatDistribution(0.05, 0.5)}  # the Gaussian exploration of TD3 and DDPG
_Q_LEARNING = {**_COMMON, "learning_rate": _log_uniform(1e-5, 1e-3),
               "batch_size": CategoricalDistribution((32, 64, 128, 256)),
               "train_freq": CategoricalDistribution((1, 4, 8)),
               "target_update_interval": IntDistribution(50, 2_000, log=True),
               "exploration_fraction": FloatDistribution(0.05, 0.5),
               "exploration_final_eps": FloatDistribution(0.01, 0.2)}
_ON_POLICY = {**_COMMON, "learning_rate": _log_uniform(1e-5, 1e-3), "ent_coef": _log_uniform(1e-8, 1e-1),
              "gae_lambda": CategoricalDistribution((0.9, 0.95, 0.98, 1.0))}

SEARCH_SPACES: dict[str, SearchSpace] = {
    "TD3": SearchSpace({**_OFF_POLICY, **_TARGET, **_NOISE}, one_update_per_step=True),
    "DDPG": SearchSpace({**_OFF_POLICY, **_TARGET, **_NOISE}, one_update_per_step=True),
    "SAC": SearchSpace({**_OFF_POLICY, **_TARGET}, one_update_per_step=True),
    "TQC": SearchSpace({**_OFF_POLICY, **_TARGET}, one_update_per_step=True),
    "CrossQ": SearchSpace(_OFF_POLICY, one_update_per_step=True),
    "DQN": SearchSpace(_Q_LEARNING),
    "QRDQN": SearchSpace(_Q_LEARNING),
    # Minibatches of 32–256 divide every rollout length here.
    "PPO": SearchSpace({**_ON_POLICY, "n_steps": CategoricalDistribution((256, 512, 1_024, 2_048)),
                        "batch_size": CategoricalDistribution((32, 64, 128, 256)),
                        "n_epochs": CategoricalDistribution((5, 10, 20)),
                        "clip_range": CategoricalDistribution((0.1, 0.2, 0.3))}),
    "A2C": SearchSpace({**_ON_POLICY, "n_steps": CategoricalDistribution((5, 8, 16, 32))}),
}


def search_space(algo: str, steps: int) -> dict[str, BaseDistribution]:
    """The distributions a study of ``algo`` at a budget of ``steps`` samples: rollouts longer than the budget
    left out (an on-policy algorithm trains whole rollouts: it would train past the budget)."""
    space = dict(SEARCH_SPACES[algorithm_class(algo).__name__].distributions)
    rollout = space.get("n_steps")
    if isinstance(rollout, CategoricalDistribution):
        fitting = tuple(n for n in rollout.choices if n <= steps)
        if not fitting:
            raise ValueError(f"steps = {steps} is below {algo}'s shortest rollout in the search, n_steps = "
                             f"{min(rollout.choices)}; raise --steps")
        space["n_steps"] = CategoricalDistribution(fitting)
    return space


def train_kwargs(algo: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """`agents.training.train` keyword arguments of a trial's ``params``: ``algo_kwargs`` over the algorithm's table
    (its policy arguments kept, the network replaced) and, where searched, ``action_noise_sigma``."""
    name = algorithm_class(algo).__name__
    sb3_args = {k: v for k, v in params.items() if k not in (NET_WIDTH, NET_DEPTH, NOISE_SIGMA)}
    policy = dict(hyperparameters(name).get("policy_kwargs", {}))
    policy["net_arch"] = [int(params[NET_WIDTH])] * int(params[NET_DEPTH])
    sb3_args["policy_kwargs"] = policy
    if SEARCH_SPACES[name].one_update_per_step:
        sb3_args["gradient_steps"] = sb3_args["train_freq"]
    kwargs: dict[str, Any] = {"algo_kwargs": sb3_args}
    if NOISE_SIGMA in params:
        kwargs["action_noise_sigma"] = float(params[NOISE_SIGMA])
    return kwargs


# --------------------------------------------------------------------------------------------- variants


@dataclass(frozen=True)
class Variant:
    """What one study tunes: an agent, an algorithm (SB3's spelling), its env options (those that differ from the
    defaults) and a step budget per trial. Build it with `Variant.of`, which checks them."""

    agent: str
    algo: str
    env: Mapping[str, Any]
    steps: int

    @classmethod
    def of(cls, agent: str, algo: str | None = None, env: Mapping[str, Any] | None = None,
           steps: int = DEFAULT_STEPS) -> Variant:
        """The variant, or a ValueError naming what cannot be tuned: an unknown agent, algorithm or env option, an
        action the algorithm cannot take, a budget within the table's learning_starts or below every rollout."""
        if agent not in AGENTS:
            raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")
        name = algorithm_class(algo or DEFAULT_ALGO).__name__
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        options = EnvOptions.from_mapping(env)
        check_action_options(agent, name, options, DemonstrationOptions(), steps)
        starts = hyperparameters(name).get("learning_starts", 0)
        if steps <= starts:
            raise ValueError(f"steps = {steps} is not above {name}'s learning_starts = {starts}: no trial would "
                             "take a gradient step; raise --steps")
        search_space(name, steps)
        defaults = EnvOptions().record()
        changed = {k: v for k, v in options.record().items() if k not in defaults or defaults[k] != v}
        return cls(agent, name, changed, steps)

    @property
    def study_name(self) -> str:
        env = json.dumps(dict(self.env), sort_keys=True, separators=(",", ":"))
        return f"{self.agent} {self.algo} steps={self.steps} env={env}"

    @property
    def space(self) -> dict[str, BaseDistribution]:
        return search_space(self.algo, self.steps)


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
                          env_options=dict(variant.env), progress=False, should_stop=stop,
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


# --------------------------------------------------------------------------------------------- references


def reference_command(days: Sequence[Scenario], store_path: str | Path) -> list[str]:
    """The `python -m benchmark` arguments that compute the days' references as ordinary cells of the store."""
    return ["run", "--controller", f"{REFERENCE_CONTROLLER},{BOUND_CONTROLLER}", "--scenarios",
            ",".join(d.name for d in days), "--run-id", REFERENCE_RUN, "--store", str(store_path)]


def run_references(days: Sequence[Scenario], store_path: str | Path, executor: str, jobs: int) -> None:
    """Compute the days' references through the suite's own run (`python -m benchmark run`)."""
    code = cli.main([*reference_command(days, store_path), "--executor", executor, "--jobs", str(jobs)])
    if code == 130:
        raise KeyboardInterrupt
    if code != 0:
        raise RuntimeError(f"computing the validation references failed (exit code {code}); run `python -m "
                           f"benchmark {' '.join(reference_command(days, store_path))}` to see why")


def ensure_references(store_path: str | Path, days: Sequence[Scenario],
                      compute: Callable[[Sequence[Scenario]], None],
                      log: Callable[[str], None]) -> list[ValidationReference]:
    """The days' references from the store; the days it lacks are computed first with ``compute`` (a day whose
    reference or bound failed there stops the tuning, named)."""
    missing = list(days)
    if Path(store_path).is_file():
        try:
            return stored_references(store_path, days)
        except MissingReferences as err:
            missing = [d for d in days if d.name in err.days]
    log(f"note: {store_path} lacks the references of {len(missing)} validation day(s) "
        f"({', '.join(d.name for d in missing)}); computing them as "
        f"`python -m benchmark {' '.join(reference_command(missing, store_path))}` does")
    compute(missing)
    return stored_references(store_path, days)


# --------------------------------------------------------------------------------------------- studies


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
        "variant": {"agent": variant.agent, "algo": variant.algo, "env": dict(variant.env), "steps": variant.steps},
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


# --------------------------------------------------------------------------------------------- show


def trials_frame(study: optuna.Study) -> pd.DataFrame:
    """One row per trial: number, state, best validation capture (a pruned trial's when it stopped), final
    capture, seed, steps trained, wall time, parameters."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        attrs = t.user_attrs
        state = "INTERRUPTED" if t.state == TrialState.FAIL and "error" not in attrs else t.state.name
        wall = attrs.get("wall_time_s")
        rows.append({"trial": t.number, "state": state,
                     "capture_pct": _number(t.value) if t.state in (TrialState.COMPLETE, TrialState.PRUNED)
                     else math.nan,
                     "final_pct": _number(attrs.get("final_capture_pct")), "seed": _count(attrs.get("seed")),
                     "steps": _count(attrs.get("timesteps")), "wall_min": _number(wall) / 60, **t.params})
    return pd.DataFrame(rows)


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _count(value: Any) -> str:
    return "–" if value is None else str(int(value))


def _budget_line(study: optuna.Study) -> str:
    steps = study.user_attrs["variant"]["steps"]
    trials = study.user_attrs.get("trials", 0)
    frozen = study.get_trials(deepcopy=False)
    counted = sum(counts(t) for t in frozen)
    used = sum(int(t.user_attrs.get("timesteps") or 0) for t in frozen if counts(t))
    return (f"budget: {trials} trials × {steps} steps = {trials * steps} env steps; {counted} trials done, "
            f"{used} env steps used (pruned trials stop early)")


def show_study(study: optuna.Study, path: Path) -> str:
    attrs = study.user_attrs
    rule = attrs["pruner"]["median"]
    lines = [f"study {study.study_name} in {path}",
             f"validation days: {', '.join(name for name, _ in attrs['validation_days'])}; an evaluation every "
             f"{attrs['eval_every']} steps",
             f"TPE (seed {attrs['sampler']['tpe_seed']} + trial), median pruning ({rule['n_startup_trials']} "
             f"startup trials, {rule['n_warmup_steps']} warm-up steps); trial n trains seed "
             f"{attrs['training_seed']} + n",
             _budget_line(study)]
    frame = trials_frame(study)
    if frame.empty:
        return "\n".join([*lines, "no trials yet"])
    with pd.option_context("display.max_rows", 1_000, "display.max_columns", 100):
        lines.append(frame.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="–"))
    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        if "error" in t.user_attrs:
            lines.append(f"trial {t.number} failed: {t.user_attrs['error']}")
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if complete:
        best = max(complete, key=lambda t: t.value)
        params = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                           for k, v in sorted(best.params.items()))
        lines.append(f"best: trial {best.number}, validation capture {best.value:.2f} % (seed "
                     f"{best.user_attrs.get('seed')}): {params}")
        lines.append(f"as train() arguments: {json.dumps(train_kwargs(attrs['variant']['algo'], best.params))}")
    return "\n".join(lines)


def show_studies(storage: optuna.storages.BaseStorage, path: Path) -> str:
    rows = []
    for summary in sorted(optuna.get_all_study_summaries(storage), key=lambda s: s.study_name):
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        frozen = study.get_trials(deepcopy=False)
        states = [t.state for t in frozen if counts(t)]
        complete = [t.value for t in frozen if t.state == TrialState.COMPLETE]
        steps = study.user_attrs.get("variant", {}).get("steps", 0)
        trials = study.user_attrs.get("trials", 0)
        rows.append({"study": summary.study_name, "trials": f"{len(states)}/{trials}",
                     "complete": states.count(TrialState.COMPLETE), "pruned": states.count(TrialState.PRUNED),
                     "failed": states.count(TrialState.FAIL), "best_pct": max(complete) if complete else math.nan,
                     "budget_env_steps": trials * steps})
    if not rows:
        return f"no studies in {path}"
    frame = pd.DataFrame(rows)
    text = f"studies in {path}\n" + frame.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="–")
    if frame["trials"].str.split("/").str[1].nunique() > 1 or frame["budget_env_steps"].nunique() > 1:
        text += "\nnote: the studies' budgets differ: compare variants tuned with the same --trials and --steps"
    return text


def show(store_path: str | Path, variant: Variant | None = None) -> str:
    """What ``tune --show`` prints: every study in the store's study database, or ``variant``'s in full."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(store_path, create=False)
    path = storage_path(store_path)
    if variant is None:
        return show_studies(storage, path)
    names = optuna.get_all_study_names(storage)
    if variant.study_name not in names:
        known = "; ".join(sorted(names)) or "none"
        raise ValueError(f"no study {variant.study_name!r} in {path} (studies: {known})")
    return show_study(optuna.load_study(study_name=variant.study_name, storage=storage), path)
