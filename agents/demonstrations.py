"""Demonstrations: training days played by the price-rank rule's setpoints (`baselines.rule`, the `rule_lmpc`
row's schedule; for direct RL through its steady-state map) through the agent's own environment, their
transitions written into the replay buffer before learning starts.

The rule's setpoint at each quarter hour becomes the agent action that asks for it (the nearest level for discrete
levels, the inverse of the centred map for a continuous setpoint, the rule's pair count for "rank_pairs", +1 for
"rank_share", 0 for "rank_rule": each then plays the rule's schedule exactly); with probability ``epsilon`` a random
action is played instead, so the buffer also holds the consequences of leaving the rule. The demonstration steps are
environment steps: they count towards the training's budget (`agents.training.train`).

With ``share`` > 0 the demonstrations stay in the loss after the agent's own transitions outnumber them: that share
of every batch is drawn from them (`DemonstrationBuffer`; RLPD's symmetric sampling, Ball et al. 2023, at 0.5).
TD3+BC (`agents.td3bc`) also imitates them: its actor draws a batch of demonstrations alone for its cloning term.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from agents.actions import ActionMap, LevelsActionMap, SetpointActionMap
from agents.envs import AsuEnv
from agents.observations import EnvOptions
from agents.rank_actions import RankActionMap
from benchmark.options import options_from_mapping
from benchmark.units import STEPS_PER_DAY


@dataclass(frozen=True)
class DemonstrationOptions:
    """``days`` demonstration days (0: none), each action replaced by a random one with probability ``epsilon``;
    ``share`` of every batch drawn from them (0: they are ordinary buffer entries, soon outnumbered)."""

    days: int = 0
    epsilon: float = 0.1
    share: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.days, int) and self.days >= 0):
            raise ValueError(f"demonstration days must be an integer >= 0, got {self.days!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"demonstration epsilon must be in [0, 1], got {self.epsilon!r}")
        if not 0.0 <= self.share < 1.0:
            raise ValueError(f"demonstration share must be in [0, 1), got {self.share!r}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> DemonstrationOptions:
        return options_from_mapping(cls, options, "demonstrations")


def check_demonstrations(agent: str, algo: str, options: EnvOptions, demo: DemonstrationOptions, steps: int,
                         algo_kwargs: Mapping[str, Any]) -> None:
    """Demonstrations are the rule's setpoints: an action that can ask for any of them (RL-LMPC's, or direct RL's
    through its steady-state map), within the budget; a share of every batch needs SB3's one-step replay buffer of
    an off-policy ``algo`` (its class name)."""
    if demo.days:
        setpoints = ("centred", "levels", "rank_pairs", "rank_share", "rank_rule")
        if agent == "direct_rl":
            setpoints = ("setpoint", *setpoints[1:])  # direct RL's centred action is four inputs
        if options.action not in setpoints:
            raise ValueError(f"demonstrations are the rule's setpoints: {agent}'s need one of the actions "
                             f"{', '.join(setpoints)} (the rule's swing is not a {options.action!r} action)")
        if demo.days * STEPS_PER_DAY >= steps:
            raise ValueError(f"{demo.days} demonstration days take {demo.days * STEPS_PER_DAY} of the {steps} "
                             "steps: no budget is left to learn")
    if demo.share and not demo.days:
        raise ValueError("a demonstration share needs demonstration days to draw from")
    if algo == "TD3BC" and not demo.days:
        raise ValueError("TD3BC imitates demonstrations: give [training] demonstrations = { days = N }")
    if algo == "TD3BC" and steps > algo_kwargs.get("buffer_size", steps):
        raise ValueError(f"TD3BC keeps imitating its demonstrations: a buffer of {algo_kwargs['buffer_size']} "
                         f"transitions would overwrite them within {steps} steps; raise buffer_size")
    if (demo.share or algo == "TD3BC") and ("replay_buffer_class" in algo_kwargs
                                            or algo_kwargs.get("n_steps", 1) != 1 or algo in ("PPO", "A2C")):
        raise ValueError("a demonstration share and TD3BC draw from SB3's one-step replay buffer: they cannot be "
                         "combined with n_steps, another replay_buffer_class or an on-policy algorithm")


class DemonstrationBuffer(ReplayBuffer):
    """A replay buffer whose first ``demonstrations`` transitions are the rule's, ``share`` of every batch drawn
    from them and the rest from the agent's own (until the agent has any, or once the buffer has wrapped over them,
    it samples as SB3's)."""

    demonstrations: int = 0
    share: float = 0.0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        if self.full or self.pos <= self.demonstrations or not self.demonstrations or not self.share:
            return super().sample(batch_size, env)
        from_demonstrations = round(self.share * batch_size)
        # NumPy's global generator, as SB3's own sampling: seeded by set_random_seed with the training.
        demonstrated = np.random.randint(0, self.demonstrations, size=from_demonstrations)  # noqa: NPY002
        own = np.random.randint(self.demonstrations, self.pos, size=batch_size - from_demonstrations)  # noqa: NPY002
        indices = np.concatenate([demonstrated, own])
        return self._get_samples(indices, env=env)

    def sample_demonstrations(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """A batch of the rule's transitions only (TD3+BC's imitation term, `agents.td3bc`)."""
        if not self.demonstrations or self.full:
            raise RuntimeError("no demonstrations left in the replay buffer to sample (none were added, or the "
                               "buffer has wrapped over them)")
        indices = np.random.randint(0, self.demonstrations, size=batch_size)  # noqa: NPY002
        return self._get_samples(indices, env=env)


def setpoint_action(action_map: SetpointActionMap | LevelsActionMap, setpoint: float) -> np.ndarray:
    """The agent action whose setpoint is (nearest to) ``setpoint``."""
    if isinstance(action_map, LevelsActionMap):
        setpoints = [action_map.inner.setpoint(action_map.normalised(i)) for i in range(action_map.levels)]
        return np.array(int(np.argmin(np.abs(np.array(setpoints) - setpoint))))
    lo, hi, centre = action_map.lower[0], action_map.upper[0], action_map.centre[0]
    side = hi - centre if setpoint >= centre else centre - lo
    action = (setpoint - centre) / side / action_map.scale if side > 0 else 0.0
    return np.array([np.clip(action, -1.0, 1.0)], dtype=np.float32)


def demonstrated_action(action_map: ActionMap, schedule: np.ndarray, step: int) -> np.ndarray:
    """The agent action that plays the rule's ``schedule`` at ``step``: a rank map's constant rule action
    (`RankActionMap.rule_action`), otherwise the setpoint's."""
    if isinstance(action_map, RankActionMap):
        return action_map.rule_action(schedule)
    return setpoint_action(action_map, float(schedule[step]))  # a centred or levels map (check_demonstrations)


def add_demonstrations(model: BaseAlgorithm, env: AsuEnv, options: DemonstrationOptions, seed: int) -> int:
    """Play ``options.days`` training days (drawn as the env draws them) with the rule (on a setpoint action, checked
    by `check_demonstrations`) and write every transition into ``model.replay_buffer``; the number of steps taken."""
    from baselines.rule import RuleOptions, rule_schedule

    rule = RuleOptions()
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    steps = 0
    obs, _ = env.reset(seed=seed)
    for _ in range(options.days):
        assert env.scenario is not None
        schedule = rule_schedule(env.params, env.scenario, rule)
        for k in range(STEPS_PER_DAY):
            action = (env.action_space.sample() if rng.random() < options.epsilon
                      else demonstrated_action(env.action_map, schedule, k))
            next_obs, reward, terminated, truncated, info = env.step(action)
            model.replay_buffer.add(obs[None], next_obs[None], np.asarray(action).reshape(1, -1),
                                    np.array([reward]), np.array([terminated]), [info])
            steps += 1
            obs = next_obs
            if terminated or truncated:
                break
        obs, _ = env.reset()
    if isinstance(model.replay_buffer, DemonstrationBuffer):
        model.replay_buffer.demonstrations, model.replay_buffer.share = steps, options.share
    return steps
