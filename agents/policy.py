"""A trained RL policy as a suite `Controller`: the registered factories `direct_rl` and `rl_lmpc`.

The controller builds the policy's observation from the controller `Observation` with the environment's own
`ObservationEncoder` (and its own previous action, as the environment does), asks the policy for its
deterministic action and maps it with the environment's own `ActionMap` (for RL-LMPC: a product setpoint tracked
by the controller's own LMPC). ``Action.stats`` reports ``inference_time_s``, the policy forward pass alone. A
stored policy is played with the observation, action and LMPC options it was trained with (its metadata).

Where the policy comes from, in this order:
- ``options["policy_path"]``: an SB3 zip saved by `model.save` (``options["algo"]`` names its algorithm,
  default TD3; ``options["env"]`` its observation and action options, default the suite's), for a policy trained
  elsewhere;
- ``config.policy``: the policy the run's training cell for this agent and seed produced (the runner passes it
  in, with its algorithm and the options it was trained with).
Option ``lmpc`` (a table of `LmpcOptions` fields) overrides the stored LMPC options of an RL-LMPC policy.

Torch runs on one thread here: a small MLP gains nothing from more, and on a busy 2-core machine two threads made
each decision 10-40 times slower (≈0.12 ms vs 1.2-4.7 ms per `predict`). The setting is per process.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from agents.actions import ActionMap, make_action_map
from agents.observations import EnvOptions, ObservationEncoder
from agents.sb3 import DEFAULT_ALGO, load_model
from benchmark.controller import Action, ControllerConfig, Observation
from benchmark.options import options_from_mapping
from benchmark.scenarios import Scenario


@dataclass(frozen=True)
class PolicyOptions:
    """Options of both agents' controllers (the module docstring says what each does); each None unless given."""

    policy_path: str | None = None
    algo: str | None = None
    lmpc: Mapping[str, Any] | None = None
    env: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.env is not None:
            EnvOptions.from_mapping(self.env)

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> PolicyOptions:
        return options_from_mapping(cls, options, "policy")


class PolicyController:
    """Plays a trained SB3 policy through an `ActionMap`, observing as its environment did."""

    def __init__(self, name: str, model: BaseAlgorithm, action_map: ActionMap,
                 env_options: EnvOptions | Mapping[str, Any] | None = None) -> None:
        self.name = name
        self.model = model
        self.action_map = action_map
        if model.action_space != action_map.space:
            raise ValueError(
                f"the loaded policy acts in {model.action_space} but {name} with these options in "
                f"{action_map.space}: was it trained for the other agent, or with other action options?"
            )
        self.encoder = ObservationEncoder(EnvOptions.from_mapping(env_options), action_map.n_actions,
                                         action_map.feature_names)
        size = int(np.prod(model.observation_space.shape))
        if size != len(self.encoder.names):
            raise ValueError(f"the loaded policy observes {size} values but these options give "
                             f"{len(self.encoder.names)}: play it with the observation options it was trained with")
        self._previous_action = np.zeros(action_map.n_actions)

    def reset(self, scenario: Scenario) -> None:
        self.action_map.reset(scenario)
        self._previous_action = np.zeros(self.action_map.n_actions)

    def act(self, observation: Observation) -> Action:
        x = self.encoder(observation, self._previous_action, self.action_map.features(observation))
        started = time.perf_counter()
        action = deterministic_action(self.model.policy, x)
        inference = time.perf_counter() - started
        self._previous_action = self.action_map.normalised(action)
        mapped = self.action_map(action, observation)
        stats = {"inference_time_s": inference}
        stats.update({k: float(v) for k, v in mapped.info.items() if isinstance(v, int | float)})
        stats.update(mapped.stats)
        return Action(
            inputs=mapped.inputs, solver_status=mapped.solver_status, solver_failed=mapped.solver_failed, stats=stats
        )


def deterministic_action(policy: BasePolicy, observation: np.ndarray) -> np.ndarray:
    """What ``policy.predict(observation, deterministic=True)`` returns for one observation, without switching
    every module to evaluation mode again at each call (which was most of a decision's 0.7 ms)."""
    if policy.training:
        policy.set_training_mode(False)
    tensor, _ = policy.obs_to_tensor(observation)
    with torch.no_grad():
        action = policy._predict(tensor, deterministic=True).cpu().numpy().reshape(policy.action_space.shape)
    if not isinstance(policy.action_space, spaces.Box):
        return action
    if policy.squash_output:
        return policy.unscale_action(action)
    return np.clip(action, policy.action_space.low, policy.action_space.high)


def load_trained(config: ControllerConfig, options: PolicyOptions, agent: str) -> tuple[bytes, str, dict[str, Any]]:
    """(policy bytes, algorithm name, metadata) for ``agent``; see the module docstring."""
    if options.policy_path is not None:
        path = Path(options.policy_path)
        if not path.is_file():
            raise FileNotFoundError(f"{agent} policy_path {str(path)!r} does not exist (expected an SB3 .zip)")
        return path.read_bytes(), options.algo if options.algo is not None else DEFAULT_ALGO, {}
    if config.policy is None:
        raise ValueError(f"{agent} needs a trained policy: play it through `python -m benchmark run`, which trains "
                         "it first, or give options.policy_path (an SB3 .zip)")
    policy = config.policy
    return policy.policy, options.algo if options.algo is not None else str(policy.algo), dict(policy.meta)


def _make(config: ControllerConfig, agent: str) -> PolicyController:
    try:
        options = PolicyOptions.from_mapping(config.options)
    except ValueError as err:
        raise ValueError(f"{agent}: {err}") from err
    policy, algo, meta = load_trained(config, options, agent)
    trained = meta.get("config", {})
    lmpc = options.lmpc if options.lmpc is not None else trained.get("lmpc_options")
    env_options = EnvOptions.from_mapping(options.env if options.env is not None else trained.get("env_options"))
    torch.set_num_threads(1)
    model = load_model(policy, algo)
    action_map = make_action_map(agent, config.params, lmpc, env_options)
    return PolicyController(agent, model, action_map, env_options)


def direct_rl_controller(config: ControllerConfig) -> PolicyController:
    """Registered factory "direct_rl": a trained direct-RL policy."""
    return _make(config, "direct_rl")


def rl_lmpc_controller(config: ControllerConfig) -> PolicyController:
    """Registered factory "rl_lmpc": a trained RL-LMPC policy over its own LMPC."""
    return _make(config, "rl_lmpc")
