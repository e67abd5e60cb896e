"""Training of the RL agents with Stable-Baselines3, learning curves, best-policy checkpoints, sample efficiency.

`train` builds the agent's environment, trains any continuous-action SB3 algorithm by name with SB3's default
hyperparameters, and every ``eval_every`` steps plays the deterministic policy on fixed validation days. The
checkpoint with the best validation return is kept as the bytes of an SB3 zip (`BaseAlgorithm.save`), so it can
go into the result store (`save_to_store`) and be reloaded by `agents.policy`. Ctrl-C stops training and returns
the best checkpoint so far with ``interrupted=True``.

Choices and why:
- DDPG and TD3 explore with `NormalActionNoise` σ = 0.1 (on the [-1, 1] action scale): SB3 gives DDPG no noise
  by default, which leaves a deterministic actor nothing to explore with; 0.1 is the value of SB3's own examples.
- One torch thread by default: small networks do not gain from more on 2 cores, and one thread makes the same
  seed give the same curve.
- Validation days `VALIDATION_DAYS`: three fixed training-period days (15 March, 15 July, 15 November 2023:
  spring, summer weekend, autumn; daily spreads 108, 89 and 59 EUR/MWh around the train median of 89), not test
  days, so model selection never sees the test set. They are left out of the default training days.
"""

from __future__ import annotations

import dataclasses
import io
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import date
from typing import Any

import numpy as np
import pandas as pd
import torch
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import set_random_seed
from tqdm import tqdm

from agents.envs import AGENTS, AsuEnv, make_env
from agents.rewards import RewardConfig
from benchmark import metrics
from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.plant import PlantParameters
from benchmark.scenarios import Scenario, get_set

# Continuous-action algorithms (DQN needs discrete actions, so it is not offered).
ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"A2C": A2C, "DDPG": DDPG, "PPO": PPO, "SAC": SAC, "TD3": TD3}
NOISY_ALGORITHMS = ("DDPG", "TD3")
ACTION_NOISE_SIGMA = 0.1
VALIDATION_DAYS = (date(2023, 3, 15), date(2023, 7, 15), date(2023, 11, 15))
CURVE_KEYS = ("timesteps", "eval_return")  # the rest of a curve's columns are extras; wall times vary by run


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    try:
        return ALGORITHMS[name.upper()]
    except KeyError:
        raise ValueError(f"unknown RL algorithm {name!r}; valid names: {', '.join(ALGORITHMS)}") from None


def load_model(policy: bytes, algo: str) -> BaseAlgorithm:
    """An SB3 model from the bytes of its saved zip (on CPU)."""
    return algorithm_class(algo).load(io.BytesIO(policy), device="cpu")


def model_bytes(model: BaseAlgorithm) -> bytes:
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()


def validation_scenarios() -> list[Scenario]:
    """The default validation days (see the module docstring)."""
    by_day = {s.day: s for s in get_set("train")}
    missing = [d for d in VALIDATION_DAYS if d not in by_day]
    if missing:
        raise ValueError(f"validation day(s) {missing} are not complete days of the 'train' set")
    return [by_day[d] for d in VALIDATION_DAYS]


def training_scenarios() -> list[Scenario]:
    """The default training days: the 'train' set without the validation days."""
    return [s for s in get_set("train") if s.day not in VALIDATION_DAYS]


# --------------------------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class Evaluation:
    """Means over the evaluation days of one deterministic pass."""

    eval_return: float  # scaled reward per day
    eval_cost: float  # electricity cost per day [currency]
    eval_violation: float  # Σ over path constraints of ∫ g/range dt [range·h] per day
    eval_terminal_dev_mol: float  # |N_tank(24 h) - target| per day
    eval_plant_failures: int  # days that ended in a plant failure (sum over days)
    eval_solver_failures: int  # intervals whose action map (the LMPC) reported a failed solve (sum over days)
    per_constraint_h: Mapping[str, float] = field(default_factory=dict)  # ∫ g dt [unit·h] per day

    def row(self) -> dict[str, float]:
        row = {
            "eval_return": self.eval_return,
            "eval_cost": self.eval_cost,
            "eval_violation": self.eval_violation,
            "eval_terminal_dev_mol": self.eval_terminal_dev_mol,
            "eval_plant_failures": self.eval_plant_failures,
            "eval_solver_failures": self.eval_solver_failures,
        }
        row.update({f"eval_viol_{k}": v for k, v in self.per_constraint_h.items()})
        return row


Predict = Callable[[np.ndarray], np.ndarray]


def evaluate(predict: Predict, env: AsuEnv, scenarios: Sequence[Scenario]) -> Evaluation:
    """Play ``predict`` (observation -> action) once on each scenario."""
    returns, costs, violations, terminal_devs, failures, solver_failures = [], [], [], [], 0, 0
    per_constraint = {c.name: 0.0 for c in PATH_CONSTRAINTS}
    for scenario in scenarios:
        obs, _ = env.reset(options={"scenario": scenario})
        total = cost = violation = 0.0
        tank = TERMINAL_TANK_MOL
        done = False
        while not done:
            obs, reward, done, truncated, info = env.step(predict(obs))
            done = done or truncated
            total += reward
            solver_failures += int(info["solver_failed"])
            if info["plant_failed"]:
                failures += 1
                continue
            cost += info["cost"]
            dt_h = env.stepper.dt_s / 3600.0
            for c in PATH_CONSTRAINTS:
                g = float(c.violation(info["outputs"][c.output]))
                per_constraint[c.name] += g * dt_h / len(scenarios)
                violation += g / (c.upper - c.lower) * dt_h
            tank = info["outputs"]["n_tank_mol"]
        returns.append(total)
        costs.append(cost)
        violations.append(violation)
        terminal_devs.append(abs(tank - TERMINAL_TANK_MOL))
    return Evaluation(
        eval_return=float(np.mean(returns)),
        eval_cost=float(np.mean(costs)),
        eval_violation=float(np.mean(violations)),
        eval_terminal_dev_mol=float(np.mean(terminal_devs)),
        eval_plant_failures=failures,
        eval_solver_failures=solver_failures,
        per_constraint_h=per_constraint,
    )


def deterministic_predict(model: BaseAlgorithm) -> Predict:
    return lambda obs: model.predict(obs, deterministic=True)[0]


# --------------------------------------------------------------------------------------------- training


@dataclass(frozen=True)
class TrainingResult:
    """Plain data of one training run: what the store keeps and what a report plots."""

    agent: str
    algo: str
    seed: int
    steps: int  # budget asked for
    timesteps: int  # steps actually taken (fewer when interrupted)
    curve: pd.DataFrame  # one row per evaluation: timesteps, eval_return, extras (see Evaluation), wall times
    best_policy: bytes  # SB3 zip of the best checkpoint by eval_return
    final_policy: bytes  # SB3 zip of the policy when training stopped
    best_timesteps: int
    best_return: float
    interrupted: bool
    wall_time_s: float
    eval_time_s: float
    validation_days: tuple[str, ...]
    config: Mapping[str, Any]  # hyperparameters and settings, for the record


class _EvalCallback(BaseCallback):
    """Evaluates every ``eval_every`` steps and keeps the best checkpoint; drives the progress bar.

    Evaluations run at the start of a rollout, after the gradient steps of the steps collected so far, so the
    policy evaluated at T steps is the one a stop at T would return. (On-policy algorithms evaluate at the first
    rollout boundary at or after each multiple of ``eval_every``.)
    """

    def __init__(self, eval_env: AsuEnv, scenarios: Sequence[Scenario], eval_every: int, bar: tqdm) -> None:
        super().__init__()
        self.eval_env, self.scenarios, self.eval_every, self.bar = eval_env, scenarios, eval_every, bar
        self.rows: list[dict[str, float]] = []
        self.best_policy: bytes | None = None
        self.best_return = -np.inf
        self.best_timesteps = 0
        self.eval_time_s = 0.0
        self._next_eval = 0
        self._started = time.perf_counter()

    def evaluate_now(self) -> None:
        t0 = time.perf_counter()
        result = evaluate(deterministic_predict(self.model), self.eval_env, self.scenarios)
        self.eval_time_s += time.perf_counter() - t0
        self._next_eval = (self.model.num_timesteps // self.eval_every + 1) * self.eval_every
        row = {"timesteps": int(self.model.num_timesteps), **result.row()}
        row["wall_time_s"] = time.perf_counter() - self._started
        row["train_time_s"] = row["wall_time_s"] - self.eval_time_s
        self.rows.append(row)
        if result.eval_return > self.best_return:  # strict: the earliest of equal checkpoints is kept
            self.best_return = result.eval_return
            self.best_timesteps = int(self.model.num_timesteps)
            self.best_policy = model_bytes(self.model)
        self.bar.set_postfix(best=f"{self.best_return:.1f}", last=f"{result.eval_return:.1f}")

    def _on_training_start(self) -> None:
        self._started = time.perf_counter()
        if not self.rows:
            self.evaluate_now()  # the untrained policy: the start of the curve

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next_eval:
            self.evaluate_now()

    def _on_step(self) -> bool:
        self.bar.update(1)
        return True


def train(
    agent: str = "direct_rl",
    algo: str = "DDPG",
    steps: int = 10_000,
    seed: int = 0,
    train_scenarios: Sequence[Scenario] | None = None,
    eval_scenarios: Sequence[Scenario] | None = None,
    eval_every: int = 1_000,
    *,
    params: PlantParameters | None = None,
    reward_config: RewardConfig | None = None,
    lmpc_options: Any = None,
    algo_kwargs: Mapping[str, Any] | None = None,
    action_noise_sigma: float = ACTION_NOISE_SIGMA,
    torch_threads: int = 1,
    progress: bool | None = None,
) -> TrainingResult:
    """Train ``agent`` ('direct_rl' | 'rl_lmpc') with SB3 ``algo`` for ``steps`` environment steps.

    Defaults: training days `training_scenarios()`, validation days `validation_scenarios()`; ``algo_kwargs``
    override SB3's defaults; ``progress`` None shows a bar only on a terminal.
    """
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")
    cls = algorithm_class(algo)
    algo = cls.__name__
    if steps < 1 or eval_every < 1:
        raise ValueError(f"steps and eval_every must be >= 1, got steps={steps}, eval_every={eval_every}")
    params = params or PlantParameters()
    reward_config = reward_config or RewardConfig()
    train_scenarios = training_scenarios() if train_scenarios is None else list(train_scenarios)
    eval_scenarios = validation_scenarios() if eval_scenarios is None else list(eval_scenarios)
    if not eval_scenarios:
        raise ValueError("training needs at least one validation scenario")
    kwargs = dict(algo_kwargs or {})

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads)
    try:
        set_random_seed(seed)
        env = make_env(agent, params, train_scenarios, reward_config, lmpc_options)
        eval_env = make_env(agent, params, eval_scenarios, reward_config, lmpc_options)
        n_actions = env.action_space.shape[0]
        if algo in NOISY_ALGORITHMS and "action_noise" not in kwargs:
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), action_noise_sigma * np.ones(n_actions))
        model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)
        show = sys.stderr.isatty() if progress is None else progress
        started = time.perf_counter()
        interrupted = False
        with tqdm(total=steps, desc=f"{agent} {algo} seed {seed}", disable=not show, leave=False) as bar:
            callback = _EvalCallback(eval_env, eval_scenarios, eval_every, bar)
            try:
                model.learn(total_timesteps=steps, callback=callback)
                if callback.rows[-1]["timesteps"] != model.num_timesteps:
                    callback.evaluate_now()  # the final policy (after its last gradient step) ends the curve
            except KeyboardInterrupt:
                interrupted = True
        if callback.best_policy is None:  # interrupted before the first evaluation finished
            callback.best_policy, callback.best_timesteps = model_bytes(model), int(model.num_timesteps)
        wall = time.perf_counter() - started
    finally:
        torch.set_num_threads(previous_threads)

    config = {
        "agent": agent,
        "algo": algo,
        "seed": seed,
        "steps": steps,
        "eval_every": eval_every,
        "action_noise_sigma": action_noise_sigma if algo in NOISY_ALGORITHMS else None,
        "algo_kwargs": {k: repr(v) for k, v in (algo_kwargs or {}).items()},
        "reward": {k: getattr(reward_config, k) for k in RewardConfig.__dataclass_fields__},
        "torch_threads": torch_threads,
        "lmpc_options": _lmpc_options_record(lmpc_options) if agent == "rl_lmpc" else None,
        "n_train_scenarios": len(train_scenarios),
    }
    config["reward"]["path_weights"] = dict(reward_config.path_weights)
    return TrainingResult(
        agent=agent,
        algo=algo,
        seed=seed,
        steps=steps,
        timesteps=int(model.num_timesteps),
        curve=pd.DataFrame(callback.rows),
        best_policy=callback.best_policy,
        final_policy=model_bytes(model),
        best_timesteps=callback.best_timesteps,
        best_return=float(callback.best_return),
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


def train_and_store(
    agent: str, algo: str, steps: int, seed: int, store: Any, run_id: str, eval_every: int = 1_000, **kwargs: Any
) -> TrainingResult:
    """`train`, then `save_to_store` (the hook `python -m benchmark train` and `run` call)."""
    result = train(agent, algo, steps, seed, eval_every=eval_every, **kwargs)
    save_to_store(store, run_id, result)
    return result


def save_to_store(store: Any, run_id: str, result: TrainingResult) -> None:
    """Write a training result into a `benchmark.store.Store`: the learning curve and the best checkpoint."""
    store.write_learning_curve(run_id, result.agent, result.seed, result.curve)
    meta = {
        "best_timesteps": result.best_timesteps,
        "best_return": result.best_return,
        "timesteps": result.timesteps,
        "interrupted": result.interrupted,
        "wall_time_s": result.wall_time_s,
        "eval_time_s": result.eval_time_s,
        "validation_days": list(result.validation_days),
        "config": result.config,
    }
    store.write_policy(run_id, result.agent, result.seed, result.algo, result.best_policy, meta)


# --------------------------------------------------------------------------------------------- sample efficiency


def steps_to_fraction(
    timesteps: Sequence[float], returns: Sequence[float], target: float, fraction: float = 0.9
) -> float:
    """First timestep whose return has closed ``fraction`` of the gap from the curve's first return to ``target``.

    Returns are negative costs, so "90 % of the target" is read as 90 % of the improvement: the threshold is
    R0 + fraction·(target - R0) with R0 the return of the untrained policy (the curve's first point). If the
    target is no better than R0 the answer is the first timestep; NaN if the curve never reaches the threshold.
    """
    t = np.asarray(timesteps, dtype=float)
    r = np.asarray(returns, dtype=float)
    if t.shape != r.shape or t.size == 0:
        raise ValueError(f"timesteps and returns must be non-empty and of equal length, got {t.shape}, {r.shape}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    threshold = r[0] + fraction * (target - r[0])
    reached = np.flatnonzero(r >= threshold)
    return float(t[reached[0]]) if reached.size else float("nan")


def sample_efficiency(
    curve: pd.DataFrame, reference_return: float | None = None, fraction: float = 0.9
) -> dict[str, float]:
    """Steps to ``fraction`` of the final return and (if given) of a reference (e.g. eNMPC) return."""
    t, r = curve["timesteps"].to_numpy(), curve["eval_return"].to_numpy()
    out = {"steps_to_final": steps_to_fraction(t, r, float(r[-1]), fraction)}
    if reference_return is not None:
        out["steps_to_reference"] = steps_to_fraction(t, r, float(reference_return), fraction)
    return out


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed at each end)."""
    if np.asarray(values).size == 0:
        raise ValueError("the IQM of no values is undefined")
    return metrics.iqm(values)


def iqm_ci(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = 2_000, seed: int = 0
) -> tuple[float, float, float]:
    """(IQM, lower, upper): percentile bootstrap CI across seeds; NaN bounds with fewer than two values.

    A seed that never reached its threshold (NaN) should be passed as the step budget (right-censored) rather
    than dropped, so a failing seed counts against the method.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        raise ValueError("the IQM of no values is undefined")
    if np.any(np.isnan(v)):
        raise ValueError("NaN in values: pass seeds that never reached the threshold as the step budget")
    return metrics.iqm_interval(v, confidence, n_resamples, seed)
