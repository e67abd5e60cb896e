"""Gymnasium environments over the shared plant: direct RL and hierarchical RL-LMPC.

Both are one `AsuEnv`, differing only in the `ActionMap` that turns the agent's action into plant inputs:
`DirectActionMap` maps four numbers onto the input box; `LmpcActionMap` maps one number onto the feasible product
range and lets its own LMPC move the four inputs to track that setpoint (agent → LMPC → plant). A trained policy
run as a `Controller` (agents/policy.py) uses the same `ObservationEncoder` and the same maps.

Actions (`EnvOptions.action`): "centred" (default) maps action 0 to the economic steady state at the day's demand
(direct: its four inputs; RL-LMPC: the demand, which the LMPC tracks at its economic target), −1 and +1 to the
bounds (or ``action_scale`` of the way there: a residual policy around the economic point), linearly on each
side, so exploration noise starts around the best steady operation instead of the box's middle; "seed" maps
[−1, 1] affinely onto the bounds (the seed paper's).

Observation (`EnvOptions.observation`), every value scaled so its usual range is about [−1, 1]:
- "seed" (17 values, the seed paper's): impurity, ΔT_IRC and tank holdup by their bounds in
  `benchmark.constraints` (lower → −1, upper → +1), tank flow by ±10 mol/s, the next 12 hourly mean prices as
  (p − 100)/100 (p in currency/MWh), time of day t as t/12 − 1; clipped to ±100.
- "suite" (default; 19 + number of actions): the same plant values and time, the prices squashed as
  arcsinh((p − 100)/100) (a −700 to 4 900 /MWh crisis day stays within ±5, while 0–200 /MWh spans ±0.88),
  ``price_hours`` hourly means (12 by default, up to 24: a look-ahead to the day's end; hours beyond the forecast
  repeat its last), then the sump holdup by its bounds (an integrator the direct agent moves through F_drain),
  the tank's deviation from its terminal target as arcsinh(h / 34 560 mol) (±1 at ≈2.4 %: the precision the
  terminal target asks for, where the bound-scaled tank moves 0.03), and the previous action. Time of day already
  says how long to the day's end, where the terminal condition applies. Clipped to ±5 (`SUITE_OBS_LIMIT`).

Episode: one scenario day, 96 intervals of 900 s from the scenario's operating point (`benchmark.episode`);
`reset(options={"scenario": s})` plays `s`, otherwise a day is drawn from the env's scenarios with its np_random,
with probability proportional to ``day_weights`` when given (training over-samples high-opportunity days). The
day's end is a true terminal state (time of day is observed), so the last step is `terminated`. A plant
integration failure also terminates, with the reward's bounded failure penalty and ``info["plant_failed"]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.rewards import DayContext, Reward, reward_from_options
from benchmark.constraints import TERMINAL_TANK_MOL, path_constraint
from benchmark.controller import Observation
from benchmark.episode import initial_state
from benchmark.options import options_from_mapping
from benchmark.plant import (
    CONTROL_INTERVAL_S,
    PlantError,
    PlantParameters,
    Stepper,
    economic_steady_state,
    evaluate_outputs,
    target_calculator,
)
from benchmark.scenarios import LOOKAHEAD_STEPS, OBSERVATION_HOURS, Scenario, get_set
from benchmark.units import STEPS_PER_DAY

SEED_OBS_LIMIT = 100.0
SUITE_OBS_LIMIT = 5.0
PRICE_CENTRE = 100.0  # currency/MWh
PRICE_SCALE = 100.0  # currency/MWh
TANK_FLOW_SCALE_MOL_S = 10.0
TANK_DEVIATION_SCALE_MOL = 34_560.0  # 2 % of the terminal target
QUARTERS_PER_HOUR = 4
LOOKAHEAD_QUARTERS = OBSERVATION_HOURS * QUARTERS_PER_HOUR  # 48: the prices the seed observation averages
OBSERVATION_KINDS = ("suite", "seed")
ACTION_KINDS = ("centred", "seed")


@dataclass(frozen=True)
class EnvOptions:
    """What the agent sees and what its action means (module docstring)."""

    observation: str = "suite"
    price_hours: int = OBSERVATION_HOURS
    action: str = "centred"
    action_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.observation not in OBSERVATION_KINDS:
            raise ValueError(f"unknown observation {self.observation!r}; valid: {', '.join(OBSERVATION_KINDS)}")
        if self.action not in ACTION_KINDS:
            raise ValueError(f"unknown action {self.action!r}; valid: {', '.join(ACTION_KINDS)}")
        if not (isinstance(self.price_hours, int) and 1 <= self.price_hours <= 24):
            raise ValueError(f"price_hours must be an integer in [1, 24], got {self.price_hours!r}")
        if not 0.0 < self.action_scale <= 1.0:
            raise ValueError(f"action_scale must be in (0, 1], got {self.action_scale!r}")
        if self.action == "seed" and self.action_scale != 1.0:
            raise ValueError("action_scale applies to centred actions only")
        if self.observation == "seed" and self.price_hours != OBSERVATION_HOURS:
            raise ValueError(f"the seed observation has {OBSERVATION_HOURS} price hours")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | EnvOptions | None) -> EnvOptions:
        if isinstance(options, EnvOptions):
            return options
        return options_from_mapping(cls, options, "observation/action")

    def record(self) -> dict[str, Any]:
        return asdict(self)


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
_SUMP_SCALING = _bounds_affine("sump")


def hourly_prices(forecast: np.ndarray, hours: int = OBSERVATION_HOURS) -> np.ndarray:
    """Means of the next ``hours`` hours' quarter-hour prices; a forecast shorter than that repeats its last
    value. For 12 hours equals `Scenario.observation_prices(step)` for `forecast = scenario.forecast(step, ...)`."""
    f = np.asarray(forecast, dtype=float)
    quarters = hours * QUARTERS_PER_HOUR
    if f.shape[0] < min(quarters, LOOKAHEAD_QUARTERS):
        raise ValueError(f"the observation needs a forecast of >= {LOOKAHEAD_QUARTERS} quarter hours, got {f.shape}")
    if f.shape[0] < quarters:
        f = np.concatenate([f, np.full(quarters - f.shape[0], f[-1])])
    return f[:quarters].reshape(hours, QUARTERS_PER_HOUR).mean(axis=1)


def squash_prices(prices: np.ndarray) -> np.ndarray:
    """arcsinh((p − 100) / 100): linear near typical prices, logarithmic for crisis and negative ones."""
    return np.arcsinh((np.asarray(prices, dtype=float) - PRICE_CENTRE) / PRICE_SCALE)


def encode_observation(outputs: Mapping[str, float], forecast: np.ndarray, time_s: float) -> np.ndarray:
    """The seed's normalised 17-vector (see the module docstring for the scaling)."""
    plant = [(outputs[name] - centre) / half for name, centre, half in _OUTPUT_SCALING]
    prices = (hourly_prices(forecast) - PRICE_CENTRE) / PRICE_SCALE
    vector = np.concatenate([plant, prices, [time_s / 3600.0 / 12.0 - 1.0]])
    return np.clip(vector, -SEED_OBS_LIMIT, SEED_OBS_LIMIT).astype(np.float32)


def suite_observation(outputs: Mapping[str, float], forecast: np.ndarray, time_s: float,
                      previous_action: np.ndarray, price_hours: int = OBSERVATION_HOURS) -> np.ndarray:
    """The suite's observation, unclipped (see the module docstring)."""
    plant = [(outputs[name] - centre) / half for name, centre, half in _OUTPUT_SCALING]
    sump = (outputs["sump_holdup_mol"] - _SUMP_SCALING[0]) / _SUMP_SCALING[1]
    tank_dev = np.arcsinh((outputs["n_tank_mol"] - TERMINAL_TANK_MOL) / TANK_DEVIATION_SCALE_MOL)
    return np.concatenate([plant, squash_prices(hourly_prices(forecast, price_hours)),
                           [time_s / 3600.0 / 12.0 - 1.0, sump, tank_dev], np.asarray(previous_action, float)])


class ObservationEncoder:
    """The observation of `EnvOptions` for an agent with ``n_actions`` actions."""

    def __init__(self, options: EnvOptions, n_actions: int) -> None:
        self.options, self.n_actions = options, n_actions
        hours = options.price_hours
        prices = tuple(f"price_h{h}" for h in range(hours))
        plant = tuple(name for name, _, _ in _OUTPUT_SCALING)
        if options.observation == "seed":
            self.names = (*plant, *prices, "time_of_day_h")
            self.limit = SEED_OBS_LIMIT
        else:
            actions = tuple(f"previous_action_{i}" for i in range(n_actions))
            self.names = (*plant, *prices, "time_of_day_h", "sump_holdup_mol", "tank_deviation", *actions)
            self.limit = SUITE_OBS_LIMIT

    def __call__(self, observation: Observation, previous_action: np.ndarray) -> np.ndarray:
        if self.options.observation == "seed":
            return encode_observation(observation.outputs, observation.forecast, observation.time_s)
        vector = suite_observation(observation.outputs, observation.forecast, observation.time_s,
                                   previous_action, self.options.price_hours)
        return np.clip(vector, -self.limit, self.limit).astype(np.float32)


def scale_action(action: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Clip to [-1, 1] and map affinely onto [lower, upper]; -1 and +1 land exactly on the bounds."""
    a = np.clip(np.asarray(action, dtype=float).reshape(np.shape(lower)), -1.0, 1.0)
    w = (a + 1.0) / 2.0
    return lower * (1.0 - w) + upper * w  # not lower + w·(upper-lower): that misses upper by round-off


def centred_action(action: np.ndarray, lower: np.ndarray, upper: np.ndarray, centre: np.ndarray,
                   scale: float = 1.0) -> np.ndarray:
    """Clip to [-1, 1]; 0 → centre, ±1 → ``scale`` of the way to the lower / upper bound, linear on each side (a
    centre on a bound leaves that side flat)."""
    a = scale * np.clip(np.asarray(action, dtype=float).reshape(np.shape(lower)), -1.0, 1.0)
    return np.where(a >= 0.0, centre + a * (upper - centre), centre + a * (centre - lower))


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
    """Direct RL: (n_MAC, ξ_tur, ξ_top, F_drain) mapped onto the input box ("centred": 0 is the scenario's
    economic steady state; "seed": affine)."""

    n_actions = 4

    def __init__(self, params: PlantParameters, kind: str = "centred", scale: float = 1.0) -> None:
        self.params, self.kind, self.scale = params, kind, scale
        self.lower, self.upper = params.bounds.as_arrays()
        self.centre = (self.lower + self.upper) / 2.0

    def reset(self, scenario: Scenario) -> None:
        if self.kind == "centred":
            point = economic_steady_state(self.params, None, scenario.demand_mol_s, scenario.initial_tank_mol)
            self.centre = np.clip(point.inputs, self.lower, self.upper)

    def inputs(self, action: np.ndarray) -> np.ndarray:
        if self.kind == "seed":
            return scale_action(action, self.lower, self.upper)
        return centred_action(action, self.lower, self.upper, self.centre, self.scale)

    def __call__(self, action: np.ndarray, observation: Observation) -> MappedAction:
        return MappedAction(inputs=self.inputs(action))


class LmpcActionMap:
    """RL-LMPC: one product-flow setpoint on `product_range(params)` ("centred": 0 is the demand), tracked by an
    LMPC at the scenario's operating point (economic targets from the target calculator, or the nominal point).

    One LMPC is built per (demand, operating point) (normally one).
    """

    n_actions = 1

    def __init__(self, params: PlantParameters, options: Any = None, kind: str = "centred", scale: float = 1.0
                 ) -> None:
        from baselines.lmpc import LmpcOptions, product_range

        self.params, self.kind, self.scale = params, kind, scale
        if options is None:
            options = LmpcOptions()
        elif isinstance(options, Mapping):
            options = LmpcOptions.from_mapping(options)
        self.options = options
        lo, hi = product_range(params)
        self.lower, self.upper = np.array([float(lo)]), np.array([float(hi)])
        self.centre = np.array([float(params.demand_mol_s)])
        self._lmpcs: dict[tuple[float, str], Any] = {}
        self._lmpc: Any = None
        self.reset_demand(params.demand_mol_s)

    def reset_demand(self, demand_mol_s: float, operating_point: str = "economic") -> None:
        from baselines.lmpc import Lmpc

        key = (float(demand_mol_s), operating_point)
        if key not in self._lmpcs:
            self._lmpcs[key] = Lmpc(self.params, self.options, demand_mol_s=key[0], operating_point=operating_point)
        self._lmpc = self._lmpcs[key]
        self.centre = np.clip(np.array([key[0]]), self.lower, self.upper)

    def reset(self, scenario: Scenario) -> None:
        self.reset_demand(scenario.demand_mol_s, scenario.operating_point)

    def setpoint(self, action: np.ndarray) -> float:
        if self.kind == "seed":
            return float(scale_action(action, self.lower, self.upper)[0])
        return float(centred_action(action, self.lower, self.upper, self.centre, self.scale)[0])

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


def day_context(params: PlantParameters, scenario: Scenario) -> DayContext:
    """The economic reward's view of a day: the economic steady state's power and the tank's valuation."""
    reference = economic_steady_state(params, None, scenario.demand_mol_s, scenario.initial_tank_mol)
    calculator = target_calculator(params, scenario.demand_mol_s, scenario.initial_tank_mol)
    return DayContext(reference_power_w=reference.p_net_w,
                      terminal_value_j_per_mol=calculator.marginal_energy_j_per_mol(),
                      mean_price=float(np.mean(scenario.prices)))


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
        self.encoder = ObservationEncoder(self.options, action_map.n_actions)
        self.stepper = Stepper(self.params, CONTROL_INTERVAL_S)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(action_map.n_actions,), dtype=np.float32)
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
        return self.encoder(self._observation, self._previous_action), {"scenario": scenario.name}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done or self._observation is None or self.scenario is None or self.day is None:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        obs, scenario, k = self._observation, self.scenario, self._observation.step
        mapped = self.action_map(action, obs)
        self._previous_action = np.clip(np.asarray(action, dtype=float).ravel(), -1.0, 1.0)
        info: dict[str, Any] = {
            "step": k, "inputs": mapped.inputs.copy(), "solver_failed": mapped.solver_failed, **mapped.info
        }
        tank_before = float(obs.outputs["n_tank_mol"])
        try:
            result = self.stepper.step(obs.state, mapped.inputs, scenario.demand_mol_s)
        except PlantError as err:
            self._done = True
            info.update(plant_failed=True, error=str(err))
            reward = self.reward.failure(STEPS_PER_DAY - k, tank_before)
            return self.encoder(obs, self._previous_action), reward, True, False, info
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
        return self.encoder(self._observation, self._previous_action), terms.total, self._done, False, info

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


def _probabilities(weights: Sequence[float] | None, n: int) -> np.ndarray | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"day_weights must be {n} finite non-negative numbers with a positive sum")
    return w / w.sum()


AGENTS = ("direct_rl", "rl_lmpc")


def make_action_map(agent: str, params: PlantParameters, lmpc_options: Any = None,
                    options: EnvOptions | Mapping[str, Any] | None = None) -> ActionMap:
    """The action map of ``agent`` ('direct_rl' or 'rl_lmpc') for the action options of ``options``."""
    o = EnvOptions.from_mapping(options)
    if agent == "direct_rl":
        return DirectActionMap(params, o.action, o.action_scale)
    if agent == "rl_lmpc":
        return LmpcActionMap(params, lmpc_options, o.action, o.action_scale)
    raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")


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
