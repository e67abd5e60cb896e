"""Gymnasium environments over the shared plant: direct RL and hierarchical RL-LMPC.

Both are one `AsuEnv`, differing only in the `ActionMap` (`agents.actions`) that turns the agent's action into
plant inputs; it observes through the `ObservationEncoder` (`agents.observations`). A trained policy run as a
`Controller` (agents/policy.py) uses the same encoder and the same maps.

Episode: one scenario day, 96 intervals of 900 s from the scenario's operating point (`benchmark.episode`);
`reset(options={"scenario": s})` plays `s`, otherwise a day is drawn from the env's scenarios with its np_random,
with probability proportional to ``day_weights`` when given (training over-samples high-opportunity days). The
day's end is a true terminal state (time of day is observed), so the last step is `terminated`. A plant
integration failure also terminates, with the reward's bounded failure penalty and ``info["plant_failed"]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.actions import ActionMap, make_action_map
from agents.observations import EnvOptions, ObservationEncoder
from agents.rewards import DayContext, Reward, reward_from_options
from benchmark.controller import Observation
from benchmark.episode import initial_state, initial_sump_mol, inventory_rates
from benchmark.metrics import inventory_price
from benchmark.plant import (
    CONTROL_INTERVAL_S,
    PlantError,
    PlantParameters,
    Stepper,
    economic_steady_state,
    evaluate_outputs,
)
from benchmark.scenarios import LOOKAHEAD_STEPS, Scenario, get_set
from benchmark.units import STEPS_PER_DAY


def day_context(params: PlantParameters, scenario: Scenario) -> DayContext:
    """The economic reward's view of a day: the economic steady state's power and the scorer's valuation of the
    day's end-of-day inventories."""
    reference = economic_steady_state(params, None, scenario.demand_mol_s, scenario.initial_tank_mol)
    return DayContext(reference_power_w=reference.p_net_w,
                      rates=inventory_rates(params, scenario.demand_mol_s, scenario.initial_tank_mol),
                      inventory_price=inventory_price(scenario.prices, scenario.inventory_price),
                      initial_sump_mol=initial_sump_mol(params, scenario))


class AsuEnv(gym.Env[np.ndarray, np.ndarray]):
    """One scenario day of the shared plant; the `ActionMap` decides what the agent's action means."""

    metadata = {"render_modes": []}  # noqa: RUF012 - gymnasium's class attribute

    def __init__(
        self,
        action_map: ActionMap,
        params: PlantParameters | None = None,
        scenarios: Sequence[Scenario] | None = None,
        reward: Reward | Mapping[str, Any] | None = None,
        options: EnvOptions | Mapping[str, Any] | None = None,
        day_weights: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        self.params = params or PlantParameters()
        self.action_map = action_map
        self.scenarios = tuple(get_set("train") if scenarios is None else scenarios)
        if not self.scenarios:
            raise ValueError("an environment needs at least one scenario to draw training days from")
        self.day_probabilities = _probabilities(day_weights, len(self.scenarios))
        self.reward = reward_from_options(reward)
        self.options = EnvOptions.from_mapping(options)
        self.encoder = ObservationEncoder(self.options, action_map.n_actions, action_map.feature_names)
        self.stepper = Stepper(self.params, CONTROL_INTERVAL_S)
        self.action_space = action_map.space
        limit = self.encoder.limit
        self.observation_space = spaces.Box(-limit, limit, shape=(len(self.encoder.names),), dtype=np.float32)
        self.scenario: Scenario | None = None
        self.day: DayContext | None = None
        self._observation: Observation | None = None
        self._previous_action = np.zeros(action_map.n_actions)
        self._done = True

    # --- gymnasium protocol ---
    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        scenario = options.get("scenario")
        if scenario is None:
            index = self.np_random.choice(len(self.scenarios), p=self.day_probabilities)
            scenario = self.scenarios[int(index)]
        elif not isinstance(scenario, Scenario):
            raise TypeError(f"options['scenario'] must be a Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.day = day_context(self.params, scenario)
        self.action_map.reset(scenario)
        state, inputs = initial_state(self.params, scenario)
        outputs = evaluate_outputs(self.params, state, inputs, scenario.demand_mol_s)
        self._observation = self._make_observation(0, state, inputs, outputs)
        self._previous_action = np.zeros(self.action_map.n_actions)
        self._done = False
        return self._encode(self._observation), {"scenario": scenario.name}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done or self._observation is None or self.scenario is None or self.day is None:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        obs, scenario, k = self._observation, self.scenario, self._observation.step
        mapped = self.action_map(action, obs)
        self._previous_action = self.action_map.normalised(action)
        info: dict[str, Any] = {
            "step": k, "inputs": mapped.inputs.copy(), "solver_failed": mapped.solver_failed, **mapped.info
        }
        tank_before = float(obs.outputs["n_tank_mol"])
        try:
            result = self.stepper.step(obs.state, mapped.inputs, scenario.demand_mol_s)
        except PlantError as err:
            self._done = True
            info.update(plant_failed=True, error=str(err))
            reward = self.reward.failure(STEPS_PER_DAY - k, tank_before, self.day)
            return self._encode(obs), reward, True, False, info
        powers = {n: result.mean_power_w(n) for n in ("comp", "liq", "tur", "net")}
        dt = self.stepper.dt_s
        last = k + 1 >= STEPS_PER_DAY
        terms = self.reward.step(float(scenario.prices[k]), powers, tank_before, result.outputs,
                                 (k + 1) * dt / 3600.0, last, self.day)
        self._observation = self._make_observation(k + 1, result.state, mapped.inputs, result.outputs)
        self._done = last
        info.update(
            plant_failed=False,
            cost=terms.cost,
            economic=terms.economic,
            path_penalties=dict(terms.path),
            terminal_penalty=terms.terminal,
            shaping=terms.shaping,
            p_net_w=powers["net"],
            outputs=dict(result.outputs),
        )
        return self._encode(self._observation), terms.total, self._done, False, info

    # --- helpers ---
    def _encode(self, observation: Observation) -> np.ndarray:
        return self.encoder(observation, self._previous_action, self.action_map.features(observation))

    def _make_observation(self, k: int, state, inputs, outputs) -> Observation:
        assert self.scenario is not None
        if k < STEPS_PER_DAY:
            forecast = self.scenario.forecast(k, STEPS_PER_DAY + LOOKAHEAD_STEPS - k)
        else:
            # After the last decision: the forecast seen at the last step, one quarter hour on (only observed
            # as the terminal state, never acted on).
            forecast = self._observation.forecast[1:] if self._observation is not None else None
        return Observation(
            step=k,
            time_s=k * self.stepper.dt_s,
            outputs=outputs,
            state=state,
            previous_inputs=np.asarray(inputs, dtype=float),
            forecast=forecast,
        )


def _probabilities(weights: Sequence[float] | None, n: int) -> np.ndarray | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"day_weights must be {n} finite non-negative numbers with a positive sum")
    return w / w.sum()



def make_env(
    agent: str,
    params: PlantParameters | None = None,
    scenarios: Sequence[Scenario] | None = None,
    reward: Reward | Mapping[str, Any] | None = None,
    lmpc_options: Any = None,
    options: EnvOptions | Mapping[str, Any] | None = None,
    day_weights: Sequence[float] | None = None,
) -> AsuEnv:
    """The environment of ``agent`` ('direct_rl' or 'rl_lmpc')."""
    params = params or PlantParameters()
    env_options = EnvOptions.from_mapping(options)
    action_map = make_action_map(agent, params, lmpc_options, env_options)
    return AsuEnv(action_map, params, scenarios, reward, env_options, day_weights)
