"""The Stable-Baselines3 algorithms the suite trains, with one documented hyperparameter table per algorithm.

`hyperparameters(algo, preset)` gives the keyword arguments of the SB3 constructor; an experiment's
``[training] algo_kwargs`` override single entries. Preset "tuned" (the default) is the table below, in the style
of the RL Baselines3 Zoo's continuous-control settings; preset "sb3" is SB3's own defaults (the seed paper's
protocol: DDPG as it comes, plus σ = 0.1 action noise, which SB3 does not add by itself).

| | TD3 (default) | DDPG | SAC |
|---|---|---|---|
| learning_starts | 1 000 | 1 000 | 1 000 |
| batch_size | 256 | 256 | 256 |
| gamma | 1 | 1 | 1 |
| learning_rate | 1e-3 | 1e-3 | 3e-4 |
| net_arch | [256, 256] | [256, 256] | [256, 256] |
| buffer_size | 200 000 | 200 000 | 200 000 |
| action noise | N(0, 0.1) | N(0, 0.1) | (entropy, auto) |
| optimiser | Adam, fused | Adam, fused | Adam, fused |

TD3BC (TD3+BC, `agents.td3bc`) has TD3's table, with its own ``bc_alpha`` 2.5 and ``bc_decay`` 0 (the paper's).

Why: SB3's DDPG starts learning after 100 steps (one day of random actions), so its critic first fits a single
day; 1 000 steps is ten days. γ = 1, the undiscounted day (instead of the usual 0.99), because a day is a true
episode of 96 steps that the benchmark scores undiscounted, and because the economic reward's shaping is exact
only at the discount it is shaped with (`agents.rewards`, γ = 1): its potential holds the tank's terminal terms, so
a schedule that fills the tank in the cheap morning and empties it in the dear evening moves the potential by far
more than a day's opportunity, and discounted at 0.99 the morning's penalty counts in full and the evening's refund
at γ^Δt, which ranked the rule's load shift below doing nothing. RL-LMPC captured more at γ = 1, direct RL at 0.99,
so the experiment profiles set direct RL back to 0.99 (the five seeds of each: docs/findings.md). TD3's twin
critics and delayed actor updates (policy_delay 2, target noise 0.2: SB3's defaults) curb the Q over-estimation
that made single-critic DDPG chase the immediate saving of under-producing. 200 000 transitions hold every step of
a 100 000-step budget's first two thirds.
"""

from __future__ import annotations

import copy
import inspect
import io
from typing import Any

import numpy as np
from sb3_contrib import QRDQN, TQC, CrossQ
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

from agents.td3bc import TD3BC

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {
    "A2C": A2C, "DDPG": DDPG, "PPO": PPO, "SAC": SAC, "TD3": TD3, "DQN": DQN,
    # sb3-contrib: distributional critics (QR-DQN, TQC) and batch-normalised critics without targets (CrossQ).
    "QRDQN": QRDQN, "TQC": TQC, "CROSSQ": CrossQ,
    # TD3 with a behaviour-cloning actor term on demonstrations (agents.td3bc).
    "TD3BC": TD3BC,
}
DEFAULT_ALGO = "TD3"
NOISY_ALGORITHMS = ("DDPG", "TD3", "TD3BC")
# Algorithms that act in a finite set only (env option action = "levels"); A2C and PPO take either.
DISCRETE_ONLY = ("DQN", "QRDQN")
CONTINUOUS_ONLY = ("DDPG", "SAC", "TD3", "TD3BC", "TQC", "CrossQ")
ACTION_NOISE_SIGMA = 0.1
PRESETS = ("tuned", "sb3")

# Fused Adam: the same update in one kernel per parameter group, faster on CPU (docs/findings.md).
_OFF_POLICY = {"learning_starts": 1_000, "batch_size": 256, "gamma": 1.0, "buffer_size": 200_000,
               "policy_kwargs": {"net_arch": [256, 256], "optimizer_kwargs": {"fused": True}}}
# Discrete Q-learning over the levels: the off-policy table's warm-up, batch, γ and buffer; a target network
# refreshed every 250 steps (SB3's 10 000 is a whole budget) and ε-greedy exploration decaying over the first
# 30 % of 10 000 steps to 5 %. A prior, not a tuned setting: the figures and seeds are in docs/findings.md.
_Q_LEARNING = {**_OFF_POLICY, "learning_rate": 5e-4, "train_freq": 4, "gradient_steps": 1,
               "target_update_interval": 250, "exploration_fraction": 0.3, "exploration_final_eps": 0.05}
TUNED: dict[str, dict[str, Any]] = {
    "TD3": {**_OFF_POLICY, "learning_rate": 1e-3},
    "TD3BC": {**_OFF_POLICY, "learning_rate": 1e-3},
    "DDPG": {**_OFF_POLICY, "learning_rate": 1e-3},
    "SAC": {**_OFF_POLICY, "learning_rate": 3e-4},
    "TQC": {**_OFF_POLICY, "learning_rate": 3e-4},
    # CrossQ's own Adam (β1 = 0.5) and batch-renormalised critics, on the table's [256, 256] (its default critics
    # are [2048, 2048]).
    "CrossQ": {**_OFF_POLICY, "learning_rate": 1e-3, "policy_kwargs": {"net_arch": [256, 256]}},
    "DQN": _Q_LEARNING,
    # 25 quantiles instead of sb3-contrib's 200: the quantile Huber loss is quadratic in them, and at 200 the
    # updates alone take most of an hour per 10 000 steps on one core (docs/findings.md, Compute).
    "QRDQN": {**_Q_LEARNING, "policy_kwargs": {**_OFF_POLICY["policy_kwargs"], "n_quantiles": 25}},
    "PPO": {},
    "A2C": {},
}


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    try:
        return ALGORITHMS[name.upper()]
    except KeyError:
        names = ", ".join(cls.__name__ for cls in ALGORITHMS.values())
        raise ValueError(f"unknown RL algorithm {name!r}; valid names: {names}") from None


def check_action_kind(algo: str, discrete: bool) -> None:
    """Refuse an algorithm that cannot act in the environment's action space, saying which option fits."""
    name = algorithm_class(algo).__name__
    if discrete and name in CONTINUOUS_ONLY:
        raise ValueError(f"{name} acts continuously: it cannot choose among discrete levels (env action = "
                         f"'levels'); use DQN, QRDQN or PPO, or a continuous action")
    if not discrete and name in DISCRETE_ONLY:
        raise ValueError(f"{name} chooses among discrete actions: give the agent env = "
                         "{ action = 'levels', levels = K }")


def constructor_parameters(cls: type[BaseAlgorithm]) -> dict[str, inspect.Parameter]:
    """The keyword arguments ``cls`` takes: its own, and its bases' where it passes ``**kwargs`` on (TD3BC)."""
    parameters: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        own = inspect.signature(klass.__init__).parameters
        for name, parameter in own.items():
            if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY):
                parameters.setdefault(name, parameter)
        if not any(p.kind == p.VAR_KEYWORD for p in own.values()):
            break
    return parameters


def hyperparameters(algo: str, preset: str = "tuned", overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Constructor keyword arguments of ``algo`` (no action noise: `action_noise` adds it for the env): the
    preset's table with ``overrides`` over it, entry by entry and, inside ``policy_kwargs``, key by key (so
    ``policy_kwargs = { net_arch = [64, 64] }`` keeps the table's optimiser)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown hyperparameter preset {preset!r}; valid: {', '.join(PRESETS)}")
    name = algorithm_class(algo).__name__
    # Deep: SB3 keeps policy_kwargs and SAC writes into it, which must not leak into the shared table.
    table = copy.deepcopy(TUNED[name]) if preset == "tuned" else {}
    overrides = copy.deepcopy(dict(overrides or {}))
    if isinstance(overrides.get("policy_kwargs"), dict):
        overrides["policy_kwargs"] = {**table.get("policy_kwargs", {}), **overrides["policy_kwargs"]}
    table.update(overrides)
    return table


def learning_starts(model: BaseAlgorithm) -> int:
    """Steps before the first gradient step (0 for on-policy algorithms)."""
    return int(getattr(model, "learning_starts", 0))


def action_noise(algo: str, n_actions: int, sigma: float = ACTION_NOISE_SIGMA) -> NormalActionNoise | None:
    if algorithm_class(algo).__name__ not in NOISY_ALGORITHMS:
        return None
    return NormalActionNoise(np.zeros(n_actions), sigma * np.ones(n_actions))


def load_model(policy: bytes, algo: str) -> BaseAlgorithm:
    """An SB3 model from the bytes of its saved zip (on CPU)."""
    return algorithm_class(algo).load(io.BytesIO(policy), device="cpu")


def model_bytes(model: BaseAlgorithm) -> bytes:
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()
