"""The RL reward of the seed: electricity cost plus penalties for the constraint table, as pure functions.

Per control interval, in currency (the scenario's, e.g. EUR) before scaling:

    r = -price · (P_comp + P_liq - P_tur) · Δt                       economic term (interval-average powers)
        - Σ_c λ_c · g_c(y) / range_c                                 path penalties, c in PATH_CONSTRAINTS
        - λ_T · (h / range_tank)²   if t_end > t_a                   terminal constraint relaxed to a path penalty

where g_c is the distance of output y outside [lower, upper] (`PathConstraint.violation`), range_c = upper - lower
(so a weight means "currency per whole constraint range" whatever the unit), h = N_tank - TERMINAL_TANK_MOL and
t_end the time at the end of the interval. The agent sees ``reward_scale · r``.

Default weights and why (nominal plant: 0.2955 MW, so a step at 100 EUR/MWh costs ≈7.4 EUR):
- ``reward_scale`` 0.1 per currency unit: a typical step is then ≈ -0.7, O(1) as the critic's default learning rate
  expects, and a day ≈ -70.
- ``path_weight`` 100 currency per constraint range: 1 K below the 2 K ΔT_IRC limit costs 33 EUR per step, ≈4 times
  the whole electricity bill of that step, so a violation never pays; yet it stays linear, as in the seed, so a
  far-off exploratory state does not swamp the critic.
- ``terminal_weight`` 10 000 currency, ``terminal_start_h`` 20 h: the tank then counts for the last 16 intervals.
  The cheapest way to move product is ≈16 kJ/mol (air compression saved at low load), ≈4.4e-4 EUR/mol at
  100 EUR/MWh; with 16 active steps the penalty's marginal cost 2·16·λ_T·h/range² matches that at h ≈ 9 000 mol,
  0.5 % of the target level, tight enough that a day's end sits on the target. Starting at 20 h leaves the agent
  the evening peak (17-20 h) to discharge the tank before it must refill it.
- ``failure_penalty`` 2 000 currency per interval left when the plant integration fails: above the worst step
  seen with random or extreme constant inputs (≈1 500 EUR of penalties), so ending a day early never pays.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, PathConstraint, path_constraint
from benchmark.episode import step_cost
from benchmark.plant import CONTROL_INTERVAL_S

TANK_CONSTRAINT = path_constraint("tank")
_CONSTRAINT_NAMES = tuple(c.name for c in PATH_CONSTRAINTS)


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward (see the module docstring for each default and why)."""

    reward_scale: float = 0.1  # reward units per currency unit
    path_weight: float = 100.0  # currency per constraint range, for every path constraint ...
    path_weights: Mapping[str, float] = field(default_factory=dict)  # ... unless overridden here by name
    terminal_weight: float = 10_000.0  # currency per (tank range)², per interval after terminal_start_h
    terminal_start_h: float = 20.0  # t_a [h]
    failure_penalty: float = 2_000.0  # currency per interval left (including the failed one)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.path_weights) - set(_CONSTRAINT_NAMES))
        if unknown:
            raise ValueError(f"unknown path constraint(s) {unknown} in path_weights; valid: {list(_CONSTRAINT_NAMES)}")
        numbers = {
            "reward_scale": self.reward_scale,
            "path_weight": self.path_weight,
            "terminal_weight": self.terminal_weight,
            "failure_penalty": self.failure_penalty,
            **{f"path_weights[{k!r}]": v for k, v in self.path_weights.items()},
        }
        for name, value in numbers.items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"reward {name} must be a finite number >= 0, got {value!r}")
        if not 0.0 <= self.terminal_start_h <= 24.0:
            raise ValueError(f"terminal_start_h must be in [0, 24] h, got {self.terminal_start_h!r}")
        # Frozen means frozen: a caller's dict must not change the weights later.
        object.__setattr__(self, "path_weights", MappingProxyType(dict(self.path_weights)))

    @classmethod
    def from_dict(cls, options: Mapping[str, Any]) -> RewardConfig:
        valid = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(options) - valid)
        if unknown:
            raise ValueError(f"unknown reward option(s) {unknown}; valid: {sorted(valid)}")
        return cls(**options)

    def weight(self, constraint: PathConstraint) -> float:
        return float(self.path_weights.get(constraint.name, self.path_weight))


@dataclass(frozen=True)
class RewardTerms:
    """One interval's reward, term by term, in currency (``total`` is scaled: what the agent receives)."""

    economic: float  # -price · P_net · Δt
    path: Mapping[str, float]  # penalty per path constraint (>= 0)
    terminal: float  # >= 0
    total: float  # reward_scale · (economic - Σ path - terminal)

    @property
    def cost(self) -> float:
        return -self.economic

    @property
    def penalty(self) -> float:
        return float(sum(self.path.values()) + self.terminal)


def economic_reward(price_per_mwh: float, p_comp_w: float, p_liq_w: float, p_tur_w: float, dt_s: float) -> float:
    """-price · (P_comp + P_liq - P_tur) · Δt in currency (price in currency/MWh, powers in W, Δt in s)."""
    return -step_cost(price_per_mwh, p_comp_w + p_liq_w - p_tur_w, dt_s)


def path_penalties(outputs: Mapping[str, float], config: RewardConfig) -> dict[str, float]:
    """λ_c · g_c(y) / range_c for every constraint of the table, in currency."""
    return {
        c.name: config.weight(c) * float(c.violation(outputs[c.output])) / (c.upper - c.lower)
        for c in PATH_CONSTRAINTS
    }


def terminal_penalty(n_tank_mol: float, time_end_h: float, config: RewardConfig) -> float:
    """λ_T · (h / range_tank)² with h = N_tank - target, once the interval ends after t_a; else 0."""
    if time_end_h <= config.terminal_start_h:
        return 0.0
    h = (n_tank_mol - TERMINAL_TANK_MOL) / (TANK_CONSTRAINT.upper - TANK_CONSTRAINT.lower)
    return config.terminal_weight * h * h


def step_reward(
    price_per_mwh: float,
    powers_w: Mapping[str, float],
    outputs: Mapping[str, float],
    time_end_h: float,
    dt_s: float,
    config: RewardConfig,
) -> RewardTerms:
    """The reward of one interval: ``powers_w`` holds interval averages 'comp', 'liq', 'tur' [W];
    ``outputs`` the plant outputs at the end of the interval."""
    economic = economic_reward(price_per_mwh, powers_w["comp"], powers_w["liq"], powers_w["tur"], dt_s)
    path = path_penalties(outputs, config)
    terminal = terminal_penalty(outputs["n_tank_mol"], time_end_h, config)
    total = config.reward_scale * (economic - sum(path.values()) - terminal)
    return RewardTerms(economic=economic, path=path, terminal=terminal, total=float(total))


def trajectory_return(trajectory: pd.DataFrame, config: RewardConfig, dt_s: float = CONTROL_INTERVAL_S) -> float:
    """The scaled return an episode trajectory (`benchmark.episode` columns) would have earned in the env.

    Gives any controller (e.g. the eNMPC) a return on the agents' scale, the reference of `sample_efficiency`.
    """
    total = 0.0
    for row in trajectory.to_dict("records"):
        powers = {"comp": row["p_comp_w"], "liq": row["p_liq_w"], "tur": row["p_tur_w"]}
        time_end_h = (row["time_s"] + dt_s) / 3600.0
        total += step_reward(row["price"], powers, row, time_end_h, dt_s, config).total
    return total


def failure_reward(intervals_left: int, config: RewardConfig) -> float:
    """Scaled reward of an interval whose plant integration failed, ending the day with ``intervals_left``
    intervals unplayed (counting the failed one)."""
    if intervals_left < 1:
        raise ValueError(f"intervals_left must be >= 1, got {intervals_left}")
    return -config.reward_scale * config.failure_penalty * intervals_left
