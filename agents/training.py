"""Training of the RL agents with Stable-Baselines3: learning curves in capture, best-policy checkpoints, sample
efficiency that cannot flatter.

`train` builds the agent's environment (`agents.envs`, reward of `agents.rewards`), trains any continuous-action
SB3 algorithm by name (TD3 by default) with the hyperparameter table of `agents.sb3`, and every ``eval_every``
steps plays the deterministic policy on the validation days through the suite's own episode loop and scorer
(`agents.validation.score_days`): the curve is validation capture, 0 % for the economic steady state and 100 % for
the eNMPC bound. The policy evaluated at T steps is the one a stop at T would return.

Checkpoints: only evaluations after ``learning_starts`` are candidates (before it the policy is its random
initialisation; the step-0 evaluation starts the curve but is not shipped, unless a budget within learning_starts
or an early Ctrl-C leaves no candidate at all; the other evaluations up to learning_starts are skipped). The best
candidate by validation
capture (pooled savings when there is no bound) is kept as the bytes of an SB3 zip, ties keeping the earliest;
the final policy's score is reported beside it. Ctrl-C stops training and returns the best checkpoint so far with
``interrupted=True``.

One torch thread by default: small networks do not gain from more on 2 cores, and one thread makes the same seed
give the same curve. NumPy's BLAS thread count is the worker's (`benchmark.executors.worker_init`: one).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import set_random_seed
from tqdm import tqdm

from agents import validation
from agents.actions import AGENTS, make_action_map
from agents.demonstrations import DemonstrationBuffer, DemonstrationOptions, add_demonstrations
from agents.envs import day_context, make_env
from agents.observations import EnvOptions
from agents.policy import PolicyController
from agents.rewards import (
    Reward,
    reward_from_options,
    reward_record,
    trajectory_rewards,
)
from agents.sb3 import (
    ACTION_NOISE_SIGMA,
    DEFAULT_ALGO,
    action_noise,
    algorithm_class,
    constructor_parameters,
    hyperparameters,
    learning_starts,
    model_bytes,
)
from agents.training_options import SAMPLING, Sb3TrainingOptions, check_action_options
from baselines.lmpc import LmpcOptions
from benchmark.experiment import TrainingSpec
from benchmark.plant import PlantParameters
from benchmark.scenarios import Scenario, get_set, resolve_scenarios
from benchmark.stop import STOP_REQUESTED
from benchmark.training import TrainingCell, TrainingOutcome, ValidationReference, write_progress
from benchmark.units import STEPS_PER_DAY

PROGRESS_EVERY = 200  # steps between progress-file updates
CURVE_KEYS = ("timesteps", "eval_capture_pct")  # the rest of a curve's columns are extras; wall times vary by run
TRAINING_PERIOD = "train"


def validation_scenarios() -> list[Scenario]:
    """The default validation days (`agents.validation.validation_days` of the training period)."""
    return validation.validation_days(get_set(TRAINING_PERIOD))


def training_scenarios() -> list[Scenario]:
    """The default training days: the training period without the validation days."""
    return validation.training_days(get_set(TRAINING_PERIOD))


# --------------------------------------------------------------------------------------------- training


@dataclass(frozen=True)
class TrainingResult:
    """Plain data of one training run: what the store keeps and what a report plots."""

    agent: str
    algo: str
    seed: int
    steps: int  # budget asked for
    timesteps: int  # steps actually taken (fewer when interrupted)
    curve: pd.DataFrame  # one row per evaluation: timesteps, eval_capture_pct, eval_return, extras, wall times
    best_policy: bytes  # SB3 zip of the best candidate checkpoint
    final_policy: bytes  # SB3 zip of the policy when training stopped
    best_timesteps: int
    best_score: float  # validation capture of the best checkpoint (pooled savings without a bound)
    final_score: float  # the same of the last evaluation (the final policy unless interrupted between evaluations)
    interrupted: bool
    wall_time_s: float
    eval_time_s: float
    validation_days: tuple[str, ...]
    config: Mapping[str, Any]  # everything needed to replay or repeat the run


def selection_score(row: Mapping[str, float]) -> float:
    """What checkpoints are ranked by: validation capture, or pooled savings when there is no bound."""
    capture = row.get("eval_capture_pct", math.nan)
    return float(capture if np.isfinite(capture) else row.get("eval_savings_pct", math.nan))


class _EvalCallback(BaseCallback):
    """Evaluates every ``eval_every`` steps and keeps the best candidate checkpoint; drives the progress bar.

    Evaluations run at the start of a rollout, after the gradient steps of the steps collected so far, so the
    policy evaluated at T steps is the one a stop at T would return. (On-policy algorithms evaluate at the first
    rollout boundary at or after each multiple of ``eval_every``.) ``should_stop(T, score)``, asked after each
    candidate's evaluation, ends training at the next step when it says so.
    """

    def __init__(self, make_controller, evaluate, eval_every: int, bar: tqdm, progress_file: str | None = None,
                 should_stop: Callable[[int, float], bool] | None = None) -> None:
        super().__init__()
        self.make_controller, self.evaluate, self.eval_every, self.bar = make_controller, evaluate, eval_every, bar
        self.progress_file = progress_file
        self.should_stop = should_stop
        self.stopped = False
        self.rows: list[dict[str, float]] = []
        self.best_policy: bytes | None = None
        self.best_score = -np.inf
        self.best_timesteps = 0
        self.eval_time_s = 0.0
        self._next_eval = 0
        self._started = time.perf_counter()

    def evaluate_now(self, candidate: bool = True) -> None:
        t0 = time.perf_counter()
        score = self.evaluate(self.make_controller(self.model))
        self.eval_time_s += time.perf_counter() - t0
        steps = int(self.model.num_timesteps)
        self._next_eval = (steps // self.eval_every + 1) * self.eval_every
        candidate = candidate and steps > learning_starts(self.model)
        row = {"timesteps": steps, **score.row(), "candidate": candidate}
        row["wall_time_s"] = time.perf_counter() - self._started
        row["train_time_s"] = row["wall_time_s"] - self.eval_time_s
        self.rows.append(row)
        value = selection_score(row)
        if candidate and value > self.best_score:  # strict: the earliest of equal checkpoints is kept
            self.best_score, self.best_timesteps = value, steps
            self.best_policy = model_bytes(self.model)
        if candidate and self.should_stop is not None and self.should_stop(steps, value):
            self.stopped = True
        self.bar.set_postfix(best=f"{self.best_score:.1f}", last=f"{value:.1f}")

    def _on_training_start(self) -> None:
        self._started = time.perf_counter()
        if not self.rows:
            self.evaluate_now(candidate=False)  # the untrained policy (after any demonstrations): the curve's start

    def _on_rollout_start(self) -> None:
        # An evaluation at or before learning_starts could never be shipped (the policy is still its random
        # initialisation, already scored at step 0): skip it, its validation episodes cost as much as any other.
        steps = self.model.num_timesteps
        if steps < self._next_eval:
            return
        if steps > learning_starts(self.model):
            self.evaluate_now()
        else:
            self._next_eval = (steps // self.eval_every + 1) * self.eval_every

    def _on_step(self) -> bool:
        # The solvers swallow a Ctrl-C and report a failed step, which the environment would take as a plant
        # failure and train on: the run's stop request ends training here instead.
        if STOP_REQUESTED.is_set():
            raise KeyboardInterrupt
        self.bar.update(1)
        if self.progress_file and self.model.num_timesteps % PROGRESS_EVERY == 0:
            write_progress(self.progress_file, self.model.num_timesteps)
        return not self.stopped


def train(
    agent: str = "direct_rl",
    algo: str = DEFAULT_ALGO,
    steps: int = 10_000,
    seed: int = 0,
    train_scenarios: Sequence[Scenario] | None = None,
    eval_scenarios: Sequence[Scenario] | None = None,
    eval_every: int = 1_000,
    *,
    params: PlantParameters | None = None,
    reward: Mapping[str, Any] | Reward | None = None,
    env_options: Mapping[str, Any] | EnvOptions | None = None,
    lmpc_options: Any = None,
    demonstrations: Mapping[str, Any] | None = None,
    algo_kwargs: Mapping[str, Any] | None = None,
    preset: str = "tuned",
    action_noise_sigma: float = ACTION_NOISE_SIGMA,
    sampling: str = "opportunity",
    bound: bool = True,
    train_days: str = "",
    validation_days: str = "",
    operating_point: str = "economic",
    inventory_price: str = "mean",
    references: Sequence[ValidationReference] | None = None,
    torch_threads: int = 1,
    progress: bool | None = None,
    progress_file: str | None = None,
    should_stop: Callable[[int, float], bool] | None = None,
) -> TrainingResult:
    """Train ``agent`` ('direct_rl' | 'rl_lmpc') with SB3 ``algo`` for ``steps`` environment steps.

    Defaults: training days `training_scenarios()` (or the scenario set ``train_days``) drawn by ``sampling``
    ("opportunity": `validation.day_weights`; "uniform"), validation days `validation_scenarios()` (or the set
    ``validation_days``) with references from `validation.day_references`, all started at ``operating_point``
    and their end-of-day inventories valued at the ``inventory_price`` statistic
    (``bound`` False: no eNMPC bound, checkpoints ranked by pooled savings); ``preset`` and ``algo_kwargs`` give
    the SB3 hyperparameters (`agents.sb3`); ``reward`` and ``env_options`` the reward and observation/action
    options; ``references`` the validation days' references (computed here, in this process, when None);
    ``progress`` None shows a bar only on a terminal; ``progress_file`` receives the step count as training goes;
    ``demonstrations`` (`agents.demonstrations.DemonstrationOptions`) days the rule plays into the replay buffer
    first, their steps part of the ``steps`` budget; ``should_stop(timesteps, score)`` is asked after every
    candidate evaluation (its validation score, `selection_score`) and True ends training there, without a final
    evaluation (a tuner's pruning).
    """
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")
    cls = algorithm_class(algo)
    algo = cls.__name__
    if steps < 1 or eval_every < 1:
        raise ValueError(f"steps and eval_every must be >= 1, got steps={steps}, eval_every={eval_every}")
    if sampling not in SAMPLING:
        raise ValueError(f"unknown sampling {sampling!r}; valid: {', '.join(SAMPLING)}")
    params = params or PlantParameters()
    kwargs = hyperparameters(algo, preset, dict(algo_kwargs or {}))
    reward_fn = reward_from_options(reward)
    options = EnvOptions.from_mapping(env_options)
    demo = DemonstrationOptions.from_mapping(demonstrations)
    check_action_options(agent, algo, options, demo, steps, kwargs)
    if train_scenarios is None:
        train_scenarios = resolve_scenarios(train_days) if train_days else training_scenarios()
    if eval_scenarios is None:
        eval_scenarios = resolve_scenarios(validation_days) if validation_days else validation_scenarios()
    # Every episode starts at the experiment's operating point, validation and its references too.
    terms = {"operating_point": operating_point, "inventory_price": inventory_price}
    train_scenarios = [replace(s, **terms) for s in train_scenarios]
    eval_scenarios = [replace(s, **terms) for s in eval_scenarios]
    if not eval_scenarios:
        raise ValueError("training needs at least one validation scenario")
    if references is None:
        references = validation.day_references(params, eval_scenarios, bound)
    weights = validation.day_weights(train_scenarios) if sampling == "opportunity" else None

    def episode_return(trajectory: pd.DataFrame, scenario: Scenario) -> float:
        """The agent's return of a day; a day that ended early adds the reward's failure penalty."""
        day = day_context(params, scenario)
        played = float(trajectory_rewards(trajectory, reward_fn, day, scenario.initial_tank_mol).sum())
        left = STEPS_PER_DAY - len(trajectory)
        if left <= 0:
            return played
        tank = float(trajectory["n_tank_mol"].iloc[-1]) if len(trajectory) else scenario.initial_tank_mol
        return played + reward_fn.failure(left, tank, day)

    def evaluate(controller: PolicyController) -> validation.ValidationScore:
        return validation.score_days(controller, params, eval_scenarios, references, episode_return)

    def policy_controller(model: BaseAlgorithm) -> PolicyController:
        return PolicyController(agent, model, make_action_map(agent, params, lmpc_options, options), options)

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads)
    try:
        set_random_seed(seed)
        env = make_env(agent, params, train_scenarios, reward_fn, lmpc_options, options, weights)
        noise = action_noise(algo, env.action_map.n_actions, action_noise_sigma)
        if noise is not None and "action_noise" not in kwargs:
            kwargs["action_noise"] = noise
        if demo.share:
            kwargs["replay_buffer_class"] = DemonstrationBuffer
        model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)
        demonstrated = add_demonstrations(model, env, demo, seed) if demo.days else 0
        model.num_timesteps = demonstrated
        show = sys.stderr.isatty() if progress is None else progress
        started = time.perf_counter()
        interrupted = False
        with tqdm(total=steps, desc=f"{agent} {algo} seed {seed}", disable=not show, leave=False) as bar:
            callback = _EvalCallback(policy_controller, evaluate, eval_every, bar, progress_file, should_stop)
            try:
                model.learn(total_timesteps=steps - demonstrated, callback=callback,
                            reset_num_timesteps=not demonstrated)
                if not callback.stopped and callback.rows[-1]["timesteps"] != model.num_timesteps:
                    callback.evaluate_now()  # the final policy (after its last gradient step) ends the curve
            except KeyboardInterrupt:
                interrupted = True
        if callback.best_policy is None:  # no candidate yet (interrupted, or a budget within learning_starts)
            callback.best_policy, callback.best_timesteps = model_bytes(model), int(model.num_timesteps)
            callback.best_score = selection_score(callback.rows[-1]) if callback.rows else math.nan
        wall = time.perf_counter() - started
    finally:
        torch.set_num_threads(previous_threads)

    config = {
        "agent": agent,
        "algo": algo,
        "seed": seed,
        "steps": steps,
        "eval_every": eval_every,
        "preset": preset,
        "hyperparameters": {k: v if isinstance(v, int | float | str | bool) else repr(v) for k, v in kwargs.items()},
        "action_noise_sigma": action_noise_sigma if noise is not None else None,
        "reward": reward_record(reward_fn),
        "env_options": options.record(),
        "sampling": sampling,
        "bound": bound,
        "operating_point": operating_point,
        "inventory_price": inventory_price,
        "torch_threads": torch_threads,
        "lmpc_options": _lmpc_options_record(lmpc_options) if agent == "rl_lmpc" else None,
        "demonstrations": dataclasses.asdict(demo) if demo.days else None,
        "n_train_scenarios": len(train_scenarios),
    }
    curve = pd.DataFrame(callback.rows)
    return TrainingResult(
        agent=agent,
        algo=algo,
        seed=seed,
        steps=steps,
        timesteps=int(model.num_timesteps),
        curve=curve,
        best_policy=callback.best_policy,
        final_policy=model_bytes(model),
        best_timesteps=callback.best_timesteps,
        best_score=float(callback.best_score),
        final_score=selection_score(callback.rows[-1]) if callback.rows else math.nan,
        interrupted=interrupted,
        wall_time_s=wall,
        eval_time_s=callback.eval_time_s,
        validation_days=tuple(s.name for s in eval_scenarios),
        config=config,
    )


def _lmpc_options_record(options: Any) -> dict[str, Any]:
    """LMPC options as a plain dict (what `LmpcOptions.from_mapping` reads back); {} means the defaults."""
    if options is None:
        return {}
    if isinstance(options, Mapping):
        return dict(options)
    return dataclasses.asdict(options)


def outcome_meta(result: TrainingResult) -> dict[str, Any]:
    """What the store keeps beside a policy: how it was selected, its scores and timings, its options."""
    return {
        "selection": "capture" if result.config.get("bound", True) else "savings",
        "best_timesteps": result.best_timesteps,
        "best_capture_pct": result.best_score,
        "final_capture_pct": result.final_score,
        "timesteps": result.timesteps,
        "wall_time_s": result.wall_time_s,
        "eval_time_s": result.eval_time_s,
        "validation_days": list(result.validation_days),
        "config": result.config,
    }


class Sb3Trainer:
    """The `benchmark.training.Trainer` of one RL agent (registry entries ``direct_rl`` and ``rl_lmpc``, and any
    entry registered ``like`` them, e.g. the same agent under another budget: the cell's name is then the alias,
    the environment still this agent's). Its keys of the ``[training]`` table: `Sb3TrainingOptions`."""

    options_class = Sb3TrainingOptions

    def __init__(self, agent: str) -> None:
        if agent not in AGENTS:
            raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")
        self.agent = agent

    def algo(self, options: Sb3TrainingOptions) -> str:
        return options.algo

    def validation_scenarios(self, spec: TrainingSpec) -> list[Scenario]:
        return resolve_scenarios(spec.validation_days) if spec.validation_days else validation_scenarios()

    def check(self, spec: TrainingSpec, options: Sb3TrainingOptions) -> None:
        """Everything `train` would refuse, before any cell runs: the algorithm, its arguments, the reward, env
        and LMPC options, the training days, and a budget that would store an untrained policy."""
        cls = algorithm_class(options.algo)
        kwargs = hyperparameters(cls.__name__, options.preset, dict(options.algo_kwargs))
        accepted = constructor_parameters(cls)
        unknown = sorted(set(kwargs) - set(accepted))
        if unknown:
            raise ValueError(f"{cls.__name__} takes no argument(s) {unknown} (algo_kwargs)")
        if options.sampling not in SAMPLING:
            raise ValueError(f"unknown sampling {options.sampling!r}; valid: {', '.join(SAMPLING)}")
        reward_from_options(options.reward)
        check_action_options(self.agent, cls.__name__, EnvOptions.from_mapping(options.env),
                             DemonstrationOptions.from_mapping(options.demonstrations), spec.steps, kwargs)
        if self.agent == "rl_lmpc" and options.lmpc:
            LmpcOptions.from_mapping(options.lmpc)
        if spec.train_days:
            resolve_scenarios(spec.train_days)

        def default(name: str) -> Any:
            return kwargs.get(name, accepted[name].default if name in accepted else None)

        starts, rollout = default("learning_starts"), default("n_steps")
        if isinstance(starts, int) and spec.steps <= starts:
            raise ValueError(f"steps = {spec.steps} is not above {cls.__name__}'s learning_starts = {starts}: no "
                             "gradient step would be taken and the random policy stored as trained; raise steps "
                             "or lower algo_kwargs.learning_starts")
        if isinstance(rollout, int) and spec.steps < rollout:
            raise ValueError(f"steps = {spec.steps} is below {cls.__name__}'s rollout of n_steps = {rollout}: it "
                             f"would train {rollout} steps, not {spec.steps}; raise steps or lower "
                             "algo_kwargs.n_steps")

    def train(self, cell: TrainingCell) -> TrainingOutcome:
        spec, options = cell.spec, cell.options
        result = train(self.agent, options.algo, spec.steps, cell.seed, eval_every=spec.eval_every,
                       params=cell.params, reward=options.reward, env_options=options.env,
                       lmpc_options=options.lmpc or None, demonstrations=options.demonstrations,
                       algo_kwargs=options.algo_kwargs, preset=options.preset, sampling=options.sampling,
                       bound=spec.bound, train_days=spec.train_days, validation_days=spec.validation_days,
                       operating_point=cell.operating_point, inventory_price=cell.inventory_price,
                       references=list(cell.references) or None, progress=False,
                       progress_file=cell.progress_file or None)
        return TrainingOutcome(result.algo, result.best_policy, outcome_meta(result), result.curve,
                               result.interrupted)


DIRECT_RL_TRAINER = Sb3Trainer("direct_rl")
RL_LMPC_TRAINER = Sb3Trainer("rl_lmpc")
