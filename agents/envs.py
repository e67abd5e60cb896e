"""Gymnasium environments over the shared plant: direct RL and hierarchical RL-LMPC.

Both are one `AsuEnv`, differing only in the `ActionMap` that turns the agent's action into plant inputs:
`DirectActionMap` scales four numbers onto the input bounds; `LmpcActionMap` scales one number onto the feasible
product range and lets its own LMPC move the four inputs to track that setpoint (agent → LMPC → plant). A
trained policy run as a `Controller` (agents/policy.py) uses the same `encode_observation` and the same maps.

Observation (17 float32, the seed's): impurity, ΔT_IRC, tank holdup, tank flow, the next 12 hourly mean prices,
time of day. Each is scaled affinely so the usual range maps to about [-1, 1]:
- the three constrained outputs by their bounds in `benchmark.constraints` (lower → -1, upper → +1);
- tank flow by ±10 mol/s (the plant can move the tank by about -6..+6 mol/s);
- prices as (p - 100) / 100 with p in currency/MWh (a typical day-ahead day lies in 0..200);
- time of day t_d in h as t_d / 12 - 1 (0 h → -1, 24 h → +1).
Values are clipped to ±OBS_LIMIT so a wild state or price spike cannot produce an out-of-space observation.

Episode: one scenario day, 96 intervals of 900 s from the nominal steady state with the scenario's tank level;
`reset(options={"scenario": s})` plays `s`, otherwise a day is drawn from the env's scenarios with its np_random.
The day's end is a true terminal state (time of day is observed), so the last step is `terminated`. A plant
integration failure also terminates, with `rewards.failure_reward` and ``info["plant_failed"] = True``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.rewards import RewardConfig, failure_reward, step_reward
from benchmark.constraints import path_constraint
from benchmark.controller import Observation
from benchmark.episode import STEPS_PER_DAY, initial_state
from benchmark.plant import CONTROL_INTERVAL_S, PlantError, PlantParameters, Stepper, evaluate_outputs
from benchmark.scenarios import LOOKAHEAD_STEPS, OBSERVATION_HOURS, Scenario, get_set

OBS_NAMES = (
    "impurity_ppm",
    "dt_irc_k",
    "n_tank_mol",
    "f_tank_mol_s",
    *(f"price_h{h}" for h in range(OBSERVATION_HOURS)),
    "time_of_day_h",
)
OBS_LIMIT = 100.0
PRICE_CENTRE = 100.0  # currency/MWh
PRICE_SCALE = 100.0  # currency/MWh
TANK_FLOW_SCALE_MOL_S = 10.0
QUARTERS_PER_HOUR = 4
LOOKAHEAD_QUARTERS = OBSERVATION_HOURS * QUARTERS_PER_HOUR  # 48: the prices the observation averages


def _bounds_affine(name: str) -> tuple[float, float]:
    c = path_constraint(name)
    return (c.lower + c.upper) / 2, (c.upper - c.lower) / 2


# (centre, half-width) of each plant-output entry of the observation.
_OUTPUT_SCALING: tuple[tuple[str, float, float], ...] = (
    ("impurity_ppm", *_bounds_affine("impurity")),
    ("dt_irc_k", *_bounds_affine("dt_irc")),
    ("n_tank_mol", *_bounds_affine("tank")),
    ("f_tank_mol_s", 0.0, TANK_FLOW_SCALE_MOL_S),
)


def hourly_prices(forecast: np.ndarray) -> np.ndarray:
    """Means of the first 12 hours' four quarter hours of a quarter-hourly forecast (at least 48 values);
    equals `Scenario.observation_prices(step)` for `forecast = scenario.forecast(step, ...)`."""
    f = np.asarray(forecast, dtype=float)
    if f.shape[0] < LOOKAHEAD_QUARTERS:
        raise ValueError(f"the observation needs a forecast of >= {LOOKAHEAD_QUARTERS} quarter hours, got {f.shape}")
    return f[:LOOKAHEAD_QUARTERS].reshape(OBSERVATION_HOURS, QUARTERS_PER_HOUR).mean(axis=1)


def encode_observation(outputs: Mapping[str, float], forecast: np.ndarray, time_s: float) -> np.ndarray:
    """The normalised 17-vector the policy sees (see the module docstring for the scaling)."""
    plant = [(outputs[name] - centre) / half for name, centre, half in _OUTPUT_SCALING]
    prices = (hourly_prices(forecast) - PRICE_CENTRE) / PRICE_SCALE
    time_h = time_s / 3600.0
    vector = np.concatenate([plant, prices, [time_h / 12.0 - 1.0]])
    return np.clip(vector, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)


def observe(observation: Observation) -> np.ndarray:
    """`encode_observation` of a controller `Observation` (what env and trained-policy controller both call)."""
    return encode_observation(observation.outputs, observation.forecast, observation.time_s)


def scale_action(action: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Clip to [-1, 1] and map affinely onto [lower, upper]; -1 and +1 land exactly on the bounds."""
    a = np.clip(np.asarray(action, dtype=float).reshape(np.shape(lower)), -1.0, 1.0)
    w = (a + 1.0) / 2.0
    return lower * (1.0 - w) + upper * w  # not lower + w·(upper-lower): that misses upper by round-off


@dataclass(frozen=True)
class MappedAction:
    """Plant inputs for one interval and what the map wants recorded (solver health for RL-LMPC).

    ``info`` goes into the env's step info, so it must be reproducible; wall times go into ``stats`` only
    (the controller reports them).
    """

    inputs: np.ndarray
    info: Mapping[str, Any] = field(default_factory=dict)
    stats: Mapping[str, float] = field(default_factory=dict)
    solver_status: str = "ok"
    solver_failed: bool = False


class ActionMap(Protocol):
    """Turns an agent action in [-1, 1]^n into plant inputs, given what a controller would observe."""

    n_actions: int

    def reset(self, scenario: Scenario) -> None: ...

    def __call__(self, action: np.ndarray, observation: Observation) -> MappedAction: ...


class DirectActionMap:
    """Direct RL: (n_MAC, ξ_tur, ξ_top, F_drain) scaled onto the plant's input bounds."""

    n_actions = 4

    def __init__(self, params: PlantParameters) -> None:
        self.lower, self.upper = params.bounds.as_arrays()

    def reset(self, scenario: Scenario) -> None:
        pass

    def __call__(self, action: np.ndarray, observation: Observation) -> MappedAction:
        return MappedAction(inputs=scale_action(action, self.lower, self.upper))


class LmpcActionMap:
    """RL-LMPC: one product-flow setpoint scaled onto `product_range(params)`, tracked by an LMPC.

    One LMPC is built per product demand (normally one: every bundled scenario has the nominal demand).
    """

    n_actions = 1

    def __init__(self, params: PlantParameters, options: Any = None) -> None:
        from baselines.lmpc import LmpcOptions, product_range

        self.params = params
        if options is None:
            options = LmpcOptions()
        elif isinstance(options, Mapping):
            options = LmpcOptions.from_mapping(options)
        self.options = options
        lo, hi = product_range(params)
        self.lower, self.upper = np.array([float(lo)]), np.array([float(hi)])
        self._lmpcs: dict[float, Any] = {}
        self._lmpc: Any = None
        self.reset_demand(params.demand_mol_s)

    def reset_demand(self, demand_mol_s: float) -> None:
        from baselines.lmpc import Lmpc

        key = float(demand_mol_s)
        if key not in self._lmpcs:
            self._lmpcs[key] = Lmpc(self.params, self.options, demand_mol_s=key)
        self._lmpc = self._lmpcs[key]

    def reset(self, scenario: Scenario) -> None:
        self.reset_demand(scenario.demand_mol_s)

    def setpoint(self, action: np.ndarray) -> float:
        return float(scale_action(action, self.lower, self.upper)[0])

    def __call__(self, action: np.ndarray, observation: Observation) -> MappedAction:
        setpoint = self.setpoint(action)
        solution = self._lmpc.solve(observation.state, observation.previous_inputs, setpoint)
        inputs = np.asarray(solution.inputs, dtype=float)
        failed = bool(solution.failed)
        if inputs.shape != (4,) or not np.all(np.isfinite(inputs)):
            # Hold the last inputs rather than crash: the failure is recorded, not hidden.
            inputs, failed = np.asarray(observation.previous_inputs, dtype=float).copy(), True
        info = {"product_setpoint_mol_s": setpoint, "lmpc_status": str(solution.status), "lmpc_failed": failed}
        stats = {"lmpc_solve_time_s": float(solution.solve_time_s)}
        return MappedAction(inputs, info, stats, solver_status=str(solution.status), solver_failed=failed)


class AsuEnv(gym.Env[np.ndarray, np.ndarray]):
    """One scenario day of the shared plant; the `ActionMap` decides what the agent's action means."""

    metadata = {"render_modes": []}  # noqa: RUF012 - gymnasium's class attribute

    def __init__(
        self,
        action_map: ActionMap,
        params: PlantParameters | None = None,
        scenarios: Sequence[Scenario] | None = None,
        reward_config: RewardConfig | None = None,
    ) -> None:
        super().__init__()
        self.params = params or PlantParameters()
        self.action_map = action_map
        self.scenarios = tuple(get_set("train") if scenarios is None else scenarios)
        if not self.scenarios:
            raise ValueError("an environment needs at least one scenario to draw training days from")
        self.reward_config = reward_config or RewardConfig()
        self.stepper = Stepper(self.params, CONTROL_INTERVAL_S)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(action_map.n_actions,), dtype=np.float32)
        self.observation_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, shape=(len(OBS_NAMES),), dtype=np.float32)
        self.scenario: Scenario | None = None
        self._observation: Observation | None = None
        self._done = True

    # --- gymnasium protocol ---
    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        scenario = options.get("scenario")
        if scenario is None:
            scenario = self.scenarios[int(self.np_random.integers(len(self.scenarios)))]
        elif not isinstance(scenario, Scenario):
            raise TypeError(f"options['scenario'] must be a Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.action_map.reset(scenario)
        state, inputs = initial_state(self.params, scenario)
        outputs = evaluate_outputs(self.params, state, inputs, scenario.demand_mol_s)
        self._observation = self._make_observation(0, state, inputs, outputs)
        self._done = False
        return observe(self._observation), {"scenario": scenario.name}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done or self._observation is None or self.scenario is None:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        obs, scenario, k = self._observation, self.scenario, self._observation.step
        mapped = self.action_map(action, obs)
        info: dict[str, Any] = {
            "step": k, "inputs": mapped.inputs.copy(), "solver_failed": mapped.solver_failed, **mapped.info
        }
        try:
            result = self.stepper.step(obs.state, mapped.inputs, scenario.demand_mol_s)
        except PlantError as err:
            self._done = True
            info.update(plant_failed=True, error=str(err))
            return observe(obs), failure_reward(STEPS_PER_DAY - k, self.reward_config), True, False, info
        powers = {n: result.mean_power_w(n) for n in ("comp", "liq", "tur", "net")}
        dt = self.stepper.dt_s
        terms = step_reward(
            float(scenario.prices[k]), powers, result.outputs, (k + 1) * dt / 3600.0, dt, self.reward_config
        )
        self._observation = self._make_observation(k + 1, result.state, mapped.inputs, result.outputs)
        self._done = k + 1 >= STEPS_PER_DAY
        info.update(
            plant_failed=False,
            cost=terms.cost,
            path_penalties=dict(terms.path),
            terminal_penalty=terms.terminal,
            p_net_w=powers["net"],
            outputs=dict(result.outputs),
        )
        return observe(self._observation), terms.total, self._done, False, info

    # --- helpers ---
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


class DirectRlEnv(AsuEnv):
    """Direct RL: the action is the four plant inputs."""

    def __init__(
        self,
        params: PlantParameters | None = None,
        scenarios: Sequence[Scenario] | None = None,
        reward_config: RewardConfig | None = None,
    ) -> None:
        params = params or PlantParameters()
        super().__init__(DirectActionMap(params), params, scenarios, reward_config)


class RlLmpcEnv(AsuEnv):
    """Hierarchical RL-LMPC: the action is a product-flow setpoint that an LMPC tracks."""

    def __init__(
        self,
        params: PlantParameters | None = None,
        scenarios: Sequence[Scenario] | None = None,
        reward_config: RewardConfig | None = None,
        lmpc_options: Any = None,
    ) -> None:
        params = params or PlantParameters()
        super().__init__(LmpcActionMap(params, lmpc_options), params, scenarios, reward_config)


AGENTS = ("direct_rl", "rl_lmpc")


def make_action_map(agent: str, params: PlantParameters, lmpc_options: Any = None) -> ActionMap:
    """The action map of ``agent`` ('direct_rl' or 'rl_lmpc')."""
    if agent == "direct_rl":
        return DirectActionMap(params)
    if agent == "rl_lmpc":
        return LmpcActionMap(params, lmpc_options)
    raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")


def make_env(
    agent: str,
    params: PlantParameters | None = None,
    scenarios: Sequence[Scenario] | None = None,
    reward_config: RewardConfig | None = None,
    lmpc_options: Any = None,
) -> AsuEnv:
    """The environment of ``agent`` ('direct_rl' or 'rl_lmpc')."""
    params = params or PlantParameters()
    return AsuEnv(make_action_map(agent, params, lmpc_options), params, scenarios, reward_config)
