"""A price-rank rule, executed by the LMPC (registered name "rule_lmpc"): the yardstick a learned scheduler must beat.

At the start of the day the rule ranks the day's forecast prices and pairs the cheapest quarter hour with the
dearest, the second cheapest with the second dearest, and so on for ``pairs`` pairs. In a pair it makes ``swing``
mol/s more than the demand in the cheap quarter hour and as much less in the dear one, so the tank ends where it
started, wherever the trade pays: the power a mol/s more costs (at the cheap price) is below the power a mol/s
less saves (at the dear price), both read off the LMPC's own target calculator. Elsewhere it produces the demand.
The LMPC tracks that setpoint, held over its horizon as for SBM and RL-LMPC, so the three schedulers differ only
in how they choose the setpoint. It needs no model beyond two marginal powers and no training: what it captures
is what the price ranks alone are worth.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from baselines.lmpc import LmpcController, LmpcOptions, options_with_lmpc, product_range
from benchmark.controller import ControllerConfig
from benchmark.plant import PlantParameters, target_calculator
from benchmark.scenarios import Scenario
from benchmark.units import STEPS_PER_DAY


@dataclass(frozen=True)
class RuleOptions:
    """pairs: at most this many cheap/dear quarter-hour pairs are traded a day (default 48: every pair that pays;
    on the ten validation days of the training period, without the settle tail, 16, 24, 32, 40 and 48 pairs
    captured 43, 58, 69, 73 and 74 % of the eNMPC saving, against the bound of that time: one that ended on the
    tank's target, before the bound optimised the inventory's valuation). swing: mol/s above and
    below the demand in a pair (default 0: the largest swing both ways, the smaller of the distances from the
    demand to the ends of the LMPC's product range). settle_steps: in the day's last quarter hours the rule never
    makes less than the demand (default 8, as SBM's terminal_sump_steps): the column sump is an integrator the
    LMPC moves with the setpoint, its economic target falls below the day-start holdup at low production, and
    2 h at or above demand bring it back (on the validation days: 59 % capture then, 48.4 % against today's
    bound, the sump within 31 mol of its start; with 0, 74 %, but four days of ten end with 2 580 mol less in the
    sump, which eNMPC and SBM return).
    lmpc: options of the tracking LMPC (LmpcOptions fields)."""

    pairs: int = STEPS_PER_DAY // 2
    swing: float = 0.0
    settle_steps: int = 8
    lmpc: LmpcOptions = field(default_factory=LmpcOptions)

    def __post_init__(self) -> None:
        if not (isinstance(self.pairs, int) and 0 <= self.pairs <= STEPS_PER_DAY // 2):
            raise ValueError(f"rule pairs must be an integer in [0, {STEPS_PER_DAY // 2}], got {self.pairs!r}")
        if not (np.isfinite(self.swing) and self.swing >= 0):
            raise ValueError(f"rule swing must be >= 0 mol/s (0: the largest), got {self.swing!r}")
        if not (isinstance(self.settle_steps, int) and 0 <= self.settle_steps <= STEPS_PER_DAY):
            raise ValueError(f"rule settle_steps must be an integer in [0, {STEPS_PER_DAY}], "
                             f"got {self.settle_steps!r}")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> RuleOptions:
        return options_with_lmpc(cls, options, "rule_lmpc")


def price_orders(prices: np.ndarray, settle_steps: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The quarter hours from the cheapest up, and from the dearest down among all but the last ``settle_steps``
    (ties in time order): the rankings the rule pairs, and `agents.rank_actions.RankActionMap` acts on."""
    p = np.asarray(prices, dtype=float)
    return np.argsort(p, kind="stable"), np.argsort(-p[: max(0, p.size - settle_steps)], kind="stable")


def rank_schedule(prices: np.ndarray, demand: float, swing: float, pairs: int, up_power_w: float,
                  down_power_w: float, settle_steps: int = 0) -> np.ndarray:
    """Setpoints for ``prices``: the demand, plus ``swing`` in the i-th cheapest and minus it in the i-th dearest
    quarter hour (i < ``pairs``; the last ``settle_steps`` are never made dear) wherever
    ``dear · down_power_w > cheap · up_power_w`` (the saving of making less at the dear price beats the cost of
    making more at the cheap one; right for negative prices too)."""
    p = np.asarray(prices, dtype=float)
    if p.ndim != 1 or not np.all(np.isfinite(p)):
        raise ValueError("the rule needs a 1-D array of finite prices")
    setpoints = np.full(p.size, float(demand))
    cheap_order, dear_order = price_orders(p, settle_steps)
    for cheap, dear in zip(cheap_order[:pairs], dear_order[:pairs], strict=False):
        if cheap == dear or setpoints[cheap] != demand or setpoints[dear] != demand:
            break  # the two rankings met in the middle of the day's prices
        if p[dear] * down_power_w <= p[cheap] * up_power_w:
            break  # the pairs further in are closer still: none of them pays
        setpoints[cheap], setpoints[dear] = demand + swing, demand - swing
    return setpoints


def marginal_powers(params: PlantParameters, demand: float, swing: float) -> tuple[float, float]:
    """(W of net power a swing more costs, W a swing less saves) at the economic steady states."""
    calculator = target_calculator(params, demand)
    power = {sp: calculator.outputs(sp)["p_net_w"] for sp in (demand - swing, demand, demand + swing)}
    return power[demand + swing] - power[demand], power[demand] - power[demand - swing]


def largest_swing(params: PlantParameters, demand: float) -> float:
    """The largest swing both ways: the smaller of the distances from the demand to the product range's ends."""
    lower, upper = product_range(params)
    largest = min(demand - lower, upper - demand)
    if largest <= 0:
        raise ValueError(f"the demand {demand:g} mol/s leaves no product range to swing in "
                         f"[{lower:g}, {upper:g}] mol/s")
    return largest


def rule_setpoints(params: PlantParameters, prices: np.ndarray, demand: float, options: RuleOptions) -> np.ndarray:
    """The rule's setpoints on ``prices`` (one per quarter hour) at the product demand ``demand``."""
    largest = largest_swing(params, demand)
    swing = min(options.swing, largest) if options.swing > 0 else largest
    return rank_schedule(prices, demand, swing, options.pairs, *marginal_powers(params, demand, swing),
                         options.settle_steps)


def rule_schedule(params: PlantParameters, scenario: Scenario, options: RuleOptions) -> np.ndarray:
    """The rule's setpoints for the day, planned on the day's prices as forecast when the day begins (a day-ahead
    schedule: the forecast the first observation holds)."""
    return rule_setpoints(params, scenario.forecast(0, STEPS_PER_DAY), float(scenario.demand_mol_s), options)


class RuleController(LmpcController):
    """The price-rank rule scheduled once a day on the day's forecast (module docstring), played as the LMPC
    controller's setpoint schedule: the LMPC, its keying by demand and operating point and the decision are the
    ``lmpc`` controller's own."""

    name = "rule_lmpc"

    def __init__(self, config: ControllerConfig) -> None:
        self.rule_options = RuleOptions.from_mapping(config.options)
        super().__init__(replace(config, options=asdict(self.rule_options.lmpc)))

    def reset(self, scenario: Scenario) -> None:
        super().reset(scenario)
        self.schedule = rule_schedule(self.params, scenario, self.rule_options)
