"""RL rewards as pure functions: the suite's economic reward (default) and the seed paper's.

**Economic reward** (``kind = "economic"``, `EconomicReward`), per control interval, in currency before scaling:

    r = price · (P_ref − P_net) · Δt                                   saving against the economic steady state
        − Σ_c min(cap, λ_c · g_c(y) / range_c)                          path penalties, capped per step
        + [last interval]  V(h, h_S) − w_T · (h / h_tol)²            terminal: the scorer's valuation + a tolerance
        + γ · Φ(s') − Φ(s),  Φ(s) = V(h(s), 0) − w_T · (h(s) / h_tol)²,  Φ = 0 at the end    shaping

with P_ref the net power of the economic steady state at the day's demand, h = N_tank − TERMINAL_TANK_MOL, h_S the
sump holdup's deviation from the day's start and V the scorer's valuation of end-of-day inventories
(`benchmark.metrics.inventory_value`: the plant's surplus and shortfall rates at the day's price statistic).
Without the penalties and the tolerance term the return is the day's saving on adjusted cost, exactly what the
benchmark scores; the constant shift by P_ref leaves the optimal policy unchanged and removes the price variance a
steady policy would otherwise see. The shaping (Ng, Harada & Russell 1999) telescopes: with the shaping's γ
(``gamma``) the γ-discounted shaped return differs from the unshaped one by −Φ(s_0) alone, so the optimal policy is
unchanged, while the agent sees the tank's terminal valuation every step instead of 24 h later. Φ holds both
terminal terms (``shaping = "inventory"``, the default): a step that puts product into the tank is then paid what
the scorer will credit it at the day's end, so the load-shifting trade — power at this quarter hour's price against
product valued at the day's mean price — is in each step's reward instead of in a bootstrapped day-long return;
``"value"`` shapes the valuation alone (the tolerance term is then paid at the last step only: shaped, its
quadratic penalises every intraday excursion of the tank at once and repays it as the tank comes back, swings that
dwarf a day's saving for a schedule that fills the tank for hours before it draws it down), ``"tolerance"`` shapes
the tolerance term alone (the inventory's value then arrives at the last step), ``"none"`` turns the shaping off.
A plant failure ends the episode with −``failure_penalty`` (and the shaping to the end
state), bounded whatever the time left.

Defaults and why (sized against the economic steady state's cost of a day and its load-shifting opportunity on the
validation days; the figures are in docs/findings.md):
- ``reward_scale`` 0.1 per currency unit: a step's saving is then O(0.1–1).
- ``path_weight`` 100 currency per constraint range, ``path_cap`` 50 per constraint and step: 0.1 K below the
  ΔT_IRC floor costs 3.3 EUR a step, more than any step's saving, yet an exploratory excursion costs at most 50
  per step instead of the unbounded thousands that swamped the seed reward's critic.
- ``terminal_tolerance_mol`` 34 560 (2 % of the target) and ``terminal_weight`` 20: a 2 % miss costs 20 on top of
  its valuation, a 5 % miss 125, more than a day's opportunity on the validation days.
- ``failure_penalty`` 1 000 currency: above any day's possible saving, so failing never pays.
- ``gamma`` 1: the benchmark scores the undiscounted day, and with γ = 1 the shaped day's return is the unshaped one
  minus Φ(s_0) exactly, so each step carries the trade at its full value. Shaped with a discount below 1, the
  policy-invariance holds for the *discounted* day, whose terminal valuation is worth γ^96 (0.38 at 0.99, 0.007 at
  0.95) seen from the morning, and a per-step −(1 − γ)Φ(s') pays for holding the tank below target: validation
  capture fell when RL-LMPC was shaped at 0.95. An agent discounting a return shaped undiscounted sees the
  potential's intraday swings uncancelled; the tuned tables (`agents.sb3`) therefore discount at 1, while the
  bundled profiles train direct RL at 0.99, which measured better for it (docs/findings.md).

**Seed reward** (``kind = "seed"``, `SeedReward`): the seed paper's, unchanged:

    r = −price · (P_comp + P_liq − P_tur) · Δt − Σ_c λ_c · g_c(y) / range_c − λ_T · (h / range_tank)² [t_end > t_a]

with defaults ``reward_scale`` 0.1, ``path_weight`` 100, ``terminal_weight`` 10 000 per (tank range)² for the
intervals ending after ``terminal_start_h`` 20 h, and ``failure_penalty`` 2 000 currency per interval left.

g_c is the distance of output y outside [lower, upper] (`PathConstraint.violation`) and range_c = upper − lower, so
a weight means "currency per whole constraint range" whatever the unit. The agent sees ``reward_scale · r``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, PathConstraint, path_constraint
from benchmark.episode import step_cost
from benchmark.metrics import InventoryRates, inventory_value
from benchmark.options import options_from_mapping
from benchmark.units import CONTROL_INTERVAL_S

TANK_CONSTRAINT = path_constraint("tank")
REWARD_KINDS = ("economic", "seed")
SHAPINGS = ("inventory", "value", "tolerance", "none")
_CONSTRAINT_NAMES = tuple(c.name for c in PATH_CONSTRAINTS)


@dataclass(frozen=True)
class DayContext:
    """What the economic reward needs to know about the day: the reference's power and the inventories' valuation
    (the scorer's: `benchmark.metrics.inventory_value`)."""

    reference_power_w: float  # net power of the economic steady state at the day's demand
    rates: InventoryRates  # the plant's rates for end-of-day inventories
    inventory_price: float  # the day's price statistic they are valued at [currency/MWh]
    initial_sump_mol: float  # the sump holdup the day starts from


@dataclass(frozen=True)
class RewardTerms:
    """One interval's reward, term by term, in currency (``total`` is scaled: what the agent receives)."""

    economic: float  # seed: −price · P_net · Δt; economic: price · (P_ref − P_net) · Δt
    path: Mapping[str, float]  # penalty per path constraint (>= 0)
    terminal: float  # penalty: seed λ_T term; economic tolerance term minus the inventory's value
    shaping: float  # γΦ(s') − Φ(s) (0 for the seed)
    cost: float  # electricity cost of the interval
    total: float  # reward_scale · (economic − Σ path − terminal + shaping)

    @property
    def penalty(self) -> float:
        return float(sum(self.path.values()) + self.terminal)


def _check_weights(values: Mapping[str, float], path_weights: Mapping[str, float]) -> None:
    unknown = sorted(set(path_weights) - set(_CONSTRAINT_NAMES))
    if unknown:
        raise ValueError(f"unknown path constraint(s) {unknown} in path_weights; valid: {list(_CONSTRAINT_NAMES)}")
    for name, value in {**values, **{f"path_weights[{k!r}]": v for k, v in path_weights.items()}}.items():
        if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
            raise ValueError(f"reward {name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class SeedReward:
    """The seed paper's reward (module docstring)."""

    kind: str = "seed"
    reward_scale: float = 0.1  # reward units per currency unit
    path_weight: float = 100.0  # currency per constraint range, for every path constraint ...
    path_weights: Mapping[str, float] = field(default_factory=dict)  # ... unless overridden here by name
    terminal_weight: float = 10_000.0  # currency per (tank range)², per interval after terminal_start_h
    terminal_start_h: float = 20.0  # t_a [h]
    failure_penalty: float = 2_000.0  # currency per interval left (including the failed one)

    def __post_init__(self) -> None:
        _check_weights({"reward_scale": self.reward_scale, "path_weight": self.path_weight,
                        "terminal_weight": self.terminal_weight, "failure_penalty": self.failure_penalty},
                       self.path_weights)
        if not 0.0 <= self.terminal_start_h <= 24.0:
            raise ValueError(f"terminal_start_h must be in [0, 24] h, got {self.terminal_start_h!r}")
        # Frozen means frozen: a caller's dict must not change the weights later.
        object.__setattr__(self, "path_weights", MappingProxyType(dict(self.path_weights)))

    def weight(self, constraint: PathConstraint) -> float:
        return float(self.path_weights.get(constraint.name, self.path_weight))

    def step(self, price: float, powers_w: Mapping[str, float], tank_before_mol: float,
             outputs: Mapping[str, float], time_end_h: float, last: bool, day: DayContext) -> RewardTerms:
        """The reward of one interval: ``powers_w`` interval averages 'comp', 'liq', 'tur' [W]; ``outputs`` at
        its end."""
        economic = economic_reward(price, powers_w["comp"], powers_w["liq"], powers_w["tur"], CONTROL_INTERVAL_S)
        path = path_penalties(outputs, self)
        terminal = terminal_penalty(outputs["n_tank_mol"], time_end_h, self)
        total = self.reward_scale * (economic - sum(path.values()) - terminal)
        return RewardTerms(economic, path, terminal, 0.0, -economic, float(total))

    def failure(self, intervals_left: int, tank_before_mol: float, day: DayContext) -> float:
        return failure_reward(intervals_left, self)


@dataclass(frozen=True)
class EconomicReward:
    """The suite's reward (module docstring)."""

    kind: str = "economic"
    reward_scale: float = 0.1
    path_weight: float = 100.0
    path_weights: Mapping[str, float] = field(default_factory=dict)
    path_cap: float = 50.0  # currency per constraint and interval
    terminal_weight: float = 20.0  # currency at a miss of terminal_tolerance_mol
    terminal_tolerance_mol: float = 0.02 * TERMINAL_TANK_MOL
    failure_penalty: float = 1_000.0  # currency, once
    gamma: float = 1.0  # the shaping's discount: 1 shapes the undiscounted day the benchmark scores
    shaping: str = "inventory"  # SHAPINGS: which terminal terms the potential holds

    def __post_init__(self) -> None:
        _check_weights({"reward_scale": self.reward_scale, "path_weight": self.path_weight,
                        "path_cap": self.path_cap, "terminal_weight": self.terminal_weight,
                        "failure_penalty": self.failure_penalty}, self.path_weights)
        if not self.terminal_tolerance_mol > 0:
            raise ValueError(f"terminal_tolerance_mol must be > 0, got {self.terminal_tolerance_mol!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if self.shaping not in SHAPINGS:
            raise ValueError(f"unknown shaping {self.shaping!r}; valid: {', '.join(SHAPINGS)}")
        object.__setattr__(self, "path_weights", MappingProxyType(dict(self.path_weights)))

    def weight(self, constraint: PathConstraint) -> float:
        return float(self.path_weights.get(constraint.name, self.path_weight))

    def tolerance_penalty(self, tank_mol: float) -> float:
        """w_T · (h / h_tol)² [currency]: what the last interval pays for ending at this tank level."""
        h = (tank_mol - TERMINAL_TANK_MOL) / self.terminal_tolerance_mol
        return self.terminal_weight * h * h

    def potential(self, tank_mol: float, day: DayContext) -> float:
        """Φ: the shaping's potential, the terminal terms the last interval would pay (0 with shaping "none")."""
        value = day_inventory_value(tank_mol, day) if self.shaping in ("inventory", "value") else 0.0
        tolerance = self.tolerance_penalty(tank_mol) if self.shaping in ("inventory", "tolerance") else 0.0
        return value - tolerance

    def step(self, price: float, powers_w: Mapping[str, float], tank_before_mol: float,
             outputs: Mapping[str, float], time_end_h: float, last: bool, day: DayContext) -> RewardTerms:
        p_net = powers_w["comp"] + powers_w["liq"] - powers_w["tur"]
        cost = step_cost(price, p_net, CONTROL_INTERVAL_S)
        economic = step_cost(price, day.reference_power_w, CONTROL_INTERVAL_S) - cost
        path = {name: min(self.path_cap, value) for name, value in path_penalties(outputs, self).items()}
        tank = float(outputs["n_tank_mol"])
        terminal = (self.tolerance_penalty(tank) - day_inventory_value(tank, day, outputs["sump_holdup_mol"])
                    if last else 0.0)
        after = 0.0 if last else self.gamma * self.potential(tank, day)
        shaping = after - self.potential(tank_before_mol, day)
        total = self.reward_scale * (economic - sum(path.values()) - terminal + shaping)
        return RewardTerms(economic, path, terminal, shaping, cost, float(total))

    def failure(self, intervals_left: int, tank_before_mol: float, day: DayContext) -> float:
        if intervals_left < 1:
            raise ValueError(f"intervals_left must be >= 1, got {intervals_left}")
        return self.reward_scale * (-self.failure_penalty - self.potential(tank_before_mol, day))


Reward = SeedReward | EconomicReward
_REWARD_CLASSES: dict[str, type[SeedReward] | type[EconomicReward]] = {"economic": EconomicReward,
                                                                       "seed": SeedReward}


def reward_from_options(options: Mapping[str, Any] | Reward | None) -> Reward:
    """A reward from a mapping (``kind`` "economic", the default, or "seed", plus that kind's fields)."""
    if isinstance(options, SeedReward | EconomicReward):
        return options
    values = dict(options or {})
    kind = values.get("kind", "economic")
    if kind not in _REWARD_CLASSES:
        raise ValueError(f"unknown reward kind {kind!r}; valid: {', '.join(REWARD_KINDS)}")
    return options_from_mapping(_REWARD_CLASSES[kind], values, f"{kind} reward")


def reward_record(reward: Reward) -> dict[str, Any]:
    """A reward as plain data (what `reward_from_options` reads back)."""
    record = {f.name: getattr(reward, f.name) for f in fields(reward)}
    record["path_weights"] = dict(reward.path_weights)
    return record


def day_inventory_value(tank_mol: float, day: DayContext, sump_mol: float | None = None) -> float:
    """What the scorer credits a day for ending at this tank level (and this sump holdup; None: where it started)
    [currency] (`benchmark.metrics.inventory_value`)."""
    sump_dev = 0.0 if sump_mol is None else sump_mol - day.initial_sump_mol
    return inventory_value(tank_mol - TERMINAL_TANK_MOL, sump_dev, day.rates, day.inventory_price)


def economic_reward(price_per_mwh: float, p_comp_w: float, p_liq_w: float, p_tur_w: float, dt_s: float) -> float:
    """-price · (P_comp + P_liq - P_tur) · Δt in currency (price in currency/MWh, powers in W, Δt in s)."""
    return -step_cost(price_per_mwh, p_comp_w + p_liq_w - p_tur_w, dt_s)


def path_penalties(outputs: Mapping[str, float], reward: Reward) -> dict[str, float]:
    """λ_c · g_c(y) / range_c for every constraint of the table, in currency (uncapped)."""
    return {
        c.name: reward.weight(c) * float(c.violation(outputs[c.output])) / (c.upper - c.lower)
        for c in PATH_CONSTRAINTS
    }


def terminal_penalty(n_tank_mol: float, time_end_h: float, reward: SeedReward) -> float:
    """The seed's λ_T · (h / range_tank)² with h = N_tank - target, once the interval ends after t_a; else 0."""
    if time_end_h <= reward.terminal_start_h:
        return 0.0
    h = (n_tank_mol - TERMINAL_TANK_MOL) / (TANK_CONSTRAINT.upper - TANK_CONSTRAINT.lower)
    return reward.terminal_weight * h * h


def failure_reward(intervals_left: int, reward: SeedReward) -> float:
    """The seed's scaled reward of an interval whose plant integration failed, ``intervals_left`` intervals
    unplayed (counting the failed one)."""
    if intervals_left < 1:
        raise ValueError(f"intervals_left must be >= 1, got {intervals_left}")
    return -reward.reward_scale * reward.failure_penalty * intervals_left


def trajectory_rewards(trajectory: pd.DataFrame, reward: Reward, day: DayContext, initial_tank_mol: float
                       ) -> np.ndarray:
    """The scaled rewards an episode trajectory (`benchmark.episode` columns) would have earned in the env,
    one per row; the last row of a full day is the last interval."""
    rewards = []
    tank_before = initial_tank_mol
    n = len(trajectory)
    for i, row in enumerate(trajectory.to_dict("records")):
        powers = {"comp": row["p_comp_w"], "liq": row["p_liq_w"], "tur": row["p_tur_w"]}
        time_end_h = (row["time_s"] + CONTROL_INTERVAL_S) / 3600.0
        last = i == n - 1 and time_end_h >= 24.0 - 1e-9
        rewards.append(reward.step(row["price"], powers, tank_before, row, time_end_h, last, day).total)
        tank_before = row["n_tank_mol"]
    return np.asarray(rewards)
