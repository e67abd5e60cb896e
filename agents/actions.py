"""What an RL agent's action means: the `ActionMap` of each agent, shared by the environments and by a trained
policy played as a controller.

`DirectActionMap` maps four numbers onto the input box. A `SetpointActionMap` maps one number onto the feasible
product range and realises that setpoint as inputs: RL-LMPC's `LmpcActionMap` lets its own LMPC move the four
inputs to track it (agent → LMPC → plant); direct RL's `SteadyMapActionMap` sets them at once to the economic
steady state at the setpoint, its drain corrected by the sump's level loop (agent → steady-state map → plant, no
optimiser at decision time).

Actions (`EnvOptions.action`): "centred" (default) maps action 0 to the economic steady state at the day's demand
(direct: its four inputs; RL-LMPC: the demand, which the LMPC tracks at its economic target), −1 and +1 to the
bounds (or ``action_scale`` of the way there: a residual policy around the economic point), linearly on each
side, so exploration noise starts around the best steady operation instead of the box's middle; "seed" maps
[−1, 1] affinely onto the bounds (the seed paper's); "setpoint" (direct RL only) is RL-LMPC's centred setpoint
through the steady-state map; "levels" makes the setpoint one of ``levels`` discrete choices, the centred actions
−1, …, 0, …, +1 evenly spaced: the product range's two ends, the demand and evenly between on each side (the
optimal schedules are nearly bang-bang between the ends of the range, and a discrete choice can hold the demand
exactly, where a continuous critic jitters around it); "rank_pairs", "rank_share", "rank_rule" and "rank_ends" act
on the day's price ranks, the form of the price-rank rule (`baselines.rule`): the action sets how many of the day's
cheapest quarter hours are made above the demand and how many of its dearest below it (`agents.rank_actions`), so a
constant action is a rank rule and the critic ranks a share, not a setpoint within a mol/s. For direct RL "levels"
and the rank actions go through the steady-state map. ``terminal_guard`` (any setpoint action) clips the product
setpoint to those from which the tank can still return to its terminal target before the day's end
(`reachable_setpoint`), so the terminal target is the action map's structure rather than something the critic must
learn.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from agents.observations import EnvOptions
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.controller import Observation
from benchmark.plant import (
    INPUT_NAMES,
    PlantParameters,
    economic_steady_state,
    target_calculator,
)
from benchmark.scenarios import Scenario
from benchmark.units import CONTROL_INTERVAL_S, STEPS_PER_DAY

DRAIN_INPUT = INPUT_NAMES.index("f_drain_mol_s")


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
    """Turns an agent action (in its ``space``) into plant inputs, given what a controller would observe;
    ``normalised`` is the action as n_actions values in [-1, 1] (what the next observation repeats)."""

    n_actions: int
    space: spaces.Space

    def reset(self, scenario: Scenario) -> None: ...

    def normalised(self, action: Any) -> np.ndarray: ...

    def __call__(self, action: Any, observation: Observation) -> MappedAction: ...

    # What the map adds to the observation (names, and their values at an observation): what an action does now.
    feature_names: tuple[str, ...]

    def features(self, observation: Observation) -> np.ndarray: ...


class _NoFeatures:
    """A map whose action means the same at every step adds nothing to the observation."""

    feature_names: tuple[str, ...] = ()

    def features(self, observation: Observation) -> np.ndarray:
        return np.empty(0)


class BoxActions(_NoFeatures):
    """Continuous actions in [-1, 1]^n_actions."""

    n_actions: int

    @property
    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(self.n_actions,), dtype=np.float32)

    def normalised(self, action: Any) -> np.ndarray:
        return np.clip(np.asarray(action, dtype=float).ravel(), -1.0, 1.0)


class DirectActionMap(BoxActions):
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


def reachable_setpoint(setpoint: float, tank_dev_mol: float, steps_left: int, demand: float, lower: float,
                       upper: float, margin_steps: int) -> float:
    """``setpoint`` (mol/s) clipped to those after which the tank, ``tank_dev_mol`` off its terminal target with
    ``steps_left`` intervals to go (this one included), can still return to the target ``margin_steps`` before the
    day's end at the product range's ends [lower, upper]; at or after that point, the setpoint that returns it in
    one interval. The tank's flow is production minus demand (`benchmark.plant.model`)."""
    steps_after = max(steps_left - 1 - margin_steps, 0)
    # After this interval the deviation is tank_dev + (sp − demand)·dt; each later one moves it by at most
    # (demand − lower)·dt down and (upper − demand)·dt up.
    highest = demand + steps_after * (demand - lower) - tank_dev_mol / CONTROL_INTERVAL_S
    lowest = demand - steps_after * (upper - demand) - tank_dev_mol / CONTROL_INTERVAL_S
    lowest, highest = min(max(lowest, lower), upper), max(min(highest, upper), lower)
    return min(max(setpoint, lowest), highest)


class SetpointActionMap(BoxActions):
    """One product-flow setpoint on `product_range(params)` ("centred": 0 is the day's demand), realised as plant
    inputs by a subclass (`realise`): RL-LMPC's LMPC tracks it, direct RL's steady-state map jumps to it. With
    ``terminal_guard`` the setpoint is first held within the tank's reach of its terminal target."""

    n_actions = 1

    def __init__(self, params: PlantParameters, kind: str = "centred", scale: float = 1.0,
                 terminal_guard: bool = False) -> None:
        from baselines.lmpc import product_range
        from baselines.rule import RuleOptions

        self.params, self.kind, self.scale, self.terminal_guard = params, kind, scale, terminal_guard
        # The guard returns the tank by the rule's settle tail before the day's end: the last 2 h at or above the
        # demand let the column sump recover (`baselines.rule.RuleOptions.settle_steps`).
        self.guard_margin_steps = RuleOptions().settle_steps
        lo, hi = product_range(params)
        self.lower, self.upper = np.array([float(lo)]), np.array([float(hi)])
        self.centre = np.array([float(params.demand_mol_s)])

    def reset_demand(self, demand_mol_s: float, operating_point: str = "economic") -> None:
        self.centre = np.clip(np.array([float(demand_mol_s)]), self.lower, self.upper)

    def reset(self, scenario: Scenario) -> None:
        self.reset_demand(scenario.demand_mol_s, scenario.operating_point)

    def setpoint(self, action: np.ndarray) -> float:
        if self.kind == "seed":
            return float(scale_action(action, self.lower, self.upper)[0])
        return float(centred_action(action, self.lower, self.upper, self.centre, self.scale)[0])

    def __call__(self, action: np.ndarray, observation: Observation) -> MappedAction:
        return self.track(self.setpoint(action), observation)

    def track(self, setpoint: float, observation: Observation) -> MappedAction:
        """The inputs towards the product-flow ``setpoint`` (mol/s), held within the tank's reach of its terminal
        target with ``terminal_guard``."""
        if self.terminal_guard:
            setpoint = reachable_setpoint(
                setpoint, observation.outputs["n_tank_mol"] - TERMINAL_TANK_MOL, STEPS_PER_DAY - observation.step,
                float(self.centre[0]), float(self.lower[0]), float(self.upper[0]), self.guard_margin_steps)
        return self.realise(setpoint, observation)

    def realise(self, setpoint: float, observation: Observation) -> MappedAction:
        raise NotImplementedError


class LmpcActionMap(SetpointActionMap):
    """RL-LMPC: the setpoint tracked by an LMPC at the scenario's operating point (economic targets from the target
    calculator, or the nominal point). One LMPC is built per (demand, operating point) (normally one)."""

    def __init__(self, params: PlantParameters, options: Any = None, kind: str = "centred", scale: float = 1.0,
                 terminal_guard: bool = False) -> None:
        from baselines.lmpc import LmpcOptions

        super().__init__(params, kind, scale, terminal_guard)
        if options is None:
            options = LmpcOptions()
        elif isinstance(options, Mapping):
            options = LmpcOptions.from_mapping(options)
        self.options = options
        self._lmpcs: dict[tuple[float, str], Any] = {}
        self._lmpc: Any = None
        self.reset_demand(params.demand_mol_s)

    def reset_demand(self, demand_mol_s: float, operating_point: str = "economic") -> None:
        from baselines.lmpc import Lmpc

        key = (float(demand_mol_s), operating_point)
        if key not in self._lmpcs:
            self._lmpcs[key] = Lmpc(self.params, self.options, demand_mol_s=key[0], operating_point=operating_point)
        self._lmpc = self._lmpcs[key]
        self._lmpc.reset()
        super().reset_demand(demand_mol_s, operating_point)

    def realise(self, setpoint: float, observation: Observation) -> MappedAction:
        solution = self._lmpc.solve(observation.state, observation.previous_inputs, setpoint)
        inputs = np.asarray(solution.inputs, dtype=float)
        failed = bool(solution.failed)
        if inputs.shape != (4,) or not np.all(np.isfinite(inputs)):
            # Hold the last inputs rather than crash: the failure is recorded, not hidden.
            inputs, failed = np.asarray(observation.previous_inputs, dtype=float).copy(), True
        info = {"product_setpoint_mol_s": setpoint, "lmpc_status": str(solution.status), "lmpc_failed": failed}
        stats = {"lmpc_solve_time_s": float(solution.solve_time_s)}
        return MappedAction(inputs, info, stats, solver_status=str(solution.status), solver_failed=failed)


class SteadyMapActionMap(SetpointActionMap):
    """Direct RL on a setpoint: the four inputs set at once to the economic steady state at the setpoint (the
    target calculator's, which RL-LMPC's LMPC tracks as its target at the economic operating point; the map is the
    economic one at any operating point), with no optimiser between the agent and the plant. One feedback stays,
    the level loop a column's basic control has: the drain takes the sump's excess over that steady state's holdup
    out within one interval. A steady state's drain only balances the sump at its own holdup, so without the loop
    a jump in production leaves the sump and ΔT_IRC outside their bands for hours (the rule's schedule: 10.2 h a
    day on the validation days; with the loop 0.8 h, the transients right after a jump)."""

    def __init__(self, params: PlantParameters, kind: str = "centred", scale: float = 1.0,
                 terminal_guard: bool = False) -> None:
        super().__init__(params, kind, scale, terminal_guard)
        self.input_lower, self.input_upper = params.bounds.as_arrays()
        self.reset_demand(params.demand_mol_s)

    def reset_demand(self, demand_mol_s: float, operating_point: str = "economic") -> None:
        super().reset_demand(demand_mol_s, operating_point)
        self.calculator = target_calculator(self.params, float(demand_mol_s))

    def realise(self, setpoint: float, observation: Observation) -> MappedAction:
        inputs, holdup = self.calculator.inputs_and_sump_holdup(setpoint)
        inputs[DRAIN_INPUT] += (observation.outputs["sump_holdup_mol"] - holdup) / CONTROL_INTERVAL_S
        return MappedAction(np.clip(inputs, self.input_lower, self.input_upper), {"product_setpoint_mol_s": setpoint})


class LevelsActionMap(_NoFeatures):
    """A discrete choice among ``levels`` centred actions −1, …, +1 of a setpoint map (RL-LMPC's or direct RL's
    setpoint): level i is the centred action −1 + 2i / (levels − 1), so the middle level is the demand."""

    n_actions = 1

    def __init__(self, inner: SetpointActionMap, levels: int) -> None:
        self.inner, self.levels = inner, int(levels)
        self.actions = np.linspace(-1.0, 1.0, self.levels)

    @property
    def space(self) -> spaces.Discrete:
        return spaces.Discrete(self.levels)

    def reset(self, scenario: Scenario) -> None:
        self.inner.reset(scenario)

    def normalised(self, action: Any) -> np.ndarray:
        index = np.asarray(action).ravel()
        if index.size != 1 or not float(index[0]).is_integer() or not 0 <= int(index[0]) < self.levels:
            raise ValueError(f"a levels action is one integer in [0, {self.levels}), got {action!r}")
        return self.actions[int(index[0])].reshape(1)

    def __call__(self, action: Any, observation: Observation) -> MappedAction:
        return self.inner(self.normalised(action), observation)


# The rank actions (`agents.rank_actions`): the day's price ranks, the price-rank rule's form.
RANK_ACTIONS = ("rank_pairs", "rank_share", "rank_rule", "rank_ends")


AGENTS = ("direct_rl", "rl_lmpc")
# Setpoint actions of both agents (RL-LMPC's LMPC tracks the setpoint, direct RL's steady-state map jumps to it);
# direct RL's continuous one is "setpoint", RL-LMPC's "centred" or "seed".
SHARED_SETPOINT_ACTIONS = ("levels", *RANK_ACTIONS)
DIRECT_SETPOINT_ACTIONS = ("setpoint", *SHARED_SETPOINT_ACTIONS)


def check_agent_action(agent: str, options: EnvOptions) -> None:
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; valid agents: {', '.join(AGENTS)}")
    if options.action == "setpoint" and agent != "direct_rl":
        raise ValueError(f"action = 'setpoint' is direct RL's setpoint through the steady-state map; {agent}'s "
                         "'centred' action is its setpoint")
    if options.terminal_guard and agent == "direct_rl" and options.action not in DIRECT_SETPOINT_ACTIONS:
        raise ValueError(f"terminal_guard holds a product setpoint; direct RL's {options.action!r} action sets "
                         f"four inputs (a setpoint action: {', '.join(DIRECT_SETPOINT_ACTIONS)})")


def make_action_map(agent: str, params: PlantParameters, lmpc_options: Any = None,
                    options: EnvOptions | Mapping[str, Any] | None = None) -> ActionMap:
    """The action map of ``agent`` ('direct_rl' or 'rl_lmpc') for the action options of ``options``: direct RL's
    setpoint actions ("setpoint", "levels", the rank actions) go through the steady-state map, RL-LMPC's
    through its LMPC."""
    o = EnvOptions.from_mapping(options)
    check_agent_action(agent, o)
    guard = {"terminal_guard": o.terminal_guard}
    if agent == "direct_rl":
        if o.action in ("centred", "seed"):
            return DirectActionMap(params, o.action, o.action_scale)
        setpoints: SetpointActionMap = SteadyMapActionMap(params, "centred", o.action_scale, **guard)
    else:
        kind = "centred" if o.action in SHARED_SETPOINT_ACTIONS else o.action
        setpoints = LmpcActionMap(params, lmpc_options, kind, o.action_scale, **guard)
    if o.action == "levels":
        return LevelsActionMap(setpoints, o.levels)
    if o.action in RANK_ACTIONS:
        from agents.rank_actions import RankActionMap  # it builds on this module's setpoint maps

        return RankActionMap(setpoints, o.action)
    return setpoints
