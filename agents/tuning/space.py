"""What a study tunes: the search spaces of the algorithm families and the `Variant`.

- **Search space** (`SEARCH_SPACES`): plain data, one per algorithm family (continuous off-policy, discrete
  Q-learning, PPO, A2C), Optuna distributions over the SB3 arguments of `agents.sb3`'s table; `train_kwargs` turns
  a trial's values into `agents.training.train` arguments (the network as ``net_arch``, the table's other policy
  arguments kept). Rollout lengths above the budget are left out, so a trial never trains past ``--steps``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution

from agents.actions import AGENTS
from agents.demonstrations import DemonstrationOptions
from agents.observations import EnvOptions
from agents.rewards import reward_from_options
from agents.sb3 import DEFAULT_ALGO, algorithm_class, hyperparameters
from agents.training_options import check_action_options

DEFAULT_STEPS = 10_000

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
    # TD3+BC: TD3's space and the trade between the critic and imitation (the paper's α = 2.5 inside).
    "TD3BC": SearchSpace({**_OFF_POLICY, **_TARGET, **_NOISE, "bc_alpha": _log_uniform(0.5, 10.0),
                          "bc_decay": FloatDistribution(0.0, 1.0)}, one_update_per_step=True),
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
    # Over the table's policy arguments key by key (`agents.sb3.hyperparameters`): its optimiser is kept.
    sb3_args["policy_kwargs"] = {"net_arch": [int(params[NET_WIDTH])] * int(params[NET_DEPTH])}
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
    defaults), a step budget per trial and the reward options it trains with (`agents.rewards`; empty: the
    default reward). Build it with `Variant.of`, which checks them."""

    agent: str
    algo: str
    env: Mapping[str, Any]
    steps: int
    reward: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, agent: str, algo: str | None = None, env: Mapping[str, Any] | None = None,
           steps: int = DEFAULT_STEPS, reward: Mapping[str, Any] | None = None) -> Variant:
        """The variant, or a ValueError naming what cannot be tuned: an unknown agent, algorithm, env or reward
        option, an action the algorithm cannot take, a budget within the table's learning_starts or below every
        rollout."""
        if agent not in AGENTS:
            raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")
        name = algorithm_class(algo or DEFAULT_ALGO).__name__
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        options = EnvOptions.from_mapping(env)
        check_action_options(agent, name, options, DemonstrationOptions(), steps, {})
        starts = hyperparameters(name).get("learning_starts", 0)
        if steps <= starts:
            raise ValueError(f"steps = {steps} is not above {name}'s learning_starts = {starts}: no trial would "
                             "take a gradient step; raise --steps")
        search_space(name, steps)
        defaults = EnvOptions().record()
        changed = {k: v for k, v in options.record().items() if k not in defaults or defaults[k] != v}
        reward_from_options(reward)  # refuses an unknown kind or field, or a bad value, with its name
        return cls(agent, name, changed, steps, dict(reward or {}))

    @property
    def study_name(self) -> str:
        """Agent, algorithm, steps and env options; the reward options only where given (so a default-reward
        study keeps the name it had before rewards could be tuned with)."""
        env = json.dumps(dict(self.env), sort_keys=True, separators=(",", ":"))
        name = f"{self.agent} {self.algo} steps={self.steps} env={env}"
        if self.reward:
            name += " reward=" + json.dumps(dict(self.reward), sort_keys=True, separators=(",", ":"))
        return name

    def record(self) -> dict[str, Any]:
        """The variant as plain data (a study's attribute); the reward only where given, as in the name."""
        record = {"agent": self.agent, "algo": self.algo, "env": dict(self.env), "steps": self.steps}
        return {**record, "reward": dict(self.reward)} if self.reward else record

    @property
    def space(self) -> dict[str, BaseDistribution]:
        return search_space(self.algo, self.steps)
