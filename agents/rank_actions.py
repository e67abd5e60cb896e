"""The rank actions: a product setpoint on the day's price ranks, the form of the price-rank rule
(`baselines.rule`), realised by either agent's setpoint map (`agents.actions`): a constant action is a rank rule,
so the critic ranks a share of the day's trade, not a setpoint within a mol/s."""

from __future__ import annotations

import numpy as np

from agents.actions import RANK_ACTIONS, BoxActions, MappedAction, SetpointActionMap
from agents.observations import SUITE_OBS_LIMIT
from benchmark.controller import Observation
from benchmark.scenarios import Scenario
from benchmark.units import STEPS_PER_DAY

RANK_PAIRS = STEPS_PER_DAY // 2  # a share of 1 trades half the day's quarter hours each way


def price_positions(prices: np.ndarray, settle_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Each quarter hour's place in the rule's rankings (`baselines.rule.price_orders`): from the cheapest
    (0 = cheapest) and from the dearest (0 = dearest; the last ``settle_steps`` are never dear: placed at the
    day's length)."""
    from baselines.rule import price_orders

    cheap_order, dear_order = price_orders(prices, settle_steps)
    cheap = np.empty(cheap_order.size, dtype=int)
    cheap[cheap_order] = np.arange(cheap_order.size)
    dear = np.full(cheap_order.size, cheap_order.size, dtype=int)
    dear[dear_order] = np.arange(dear_order.size)
    return cheap, dear


class RankActionMap(BoxActions):
    """A setpoint on the day's price ranks, realised by an inner `SetpointActionMap` (RL-LMPC's LMPC, direct RL's
    steady-state map).

    At reset the day's forecast prices (as the first observation holds them: the rule's day-ahead information) are
    ranked; an action a in [−1, 1] is a count (a + 1) / 2 · N of quarter hours. "rank_pairs" (one action, N = 48): the
    cheapest that many quarter hours are made at the demand plus the rule's swing (the smaller distance to the product
    range's ends), the dearest that many at the demand minus it, so a constant action is the rule with that many pairs
    and no test of whether a pair pays. "rank_share" (one action): the same with N the pairs the rule finds paying that
    day (`baselines.rule.rule_schedule`), so +1 is the rule and the agent chooses how much of its trade to do.
    "rank_rule" (one action): the rule at the action's centre, 0, where an untrained policy and its exploration noise
    start: from −1 (the demand) to 0 a share of the rule's P paying pairs, from 0 to +1 on to every pair of the day
    (N = 48, those the rule finds not paying too).
    "rank_ends" (two actions, the cheap and the dear count, N = 48 each): the cheap quarter hours go to the range's top,
    the dear ones to its bottom, the counts chosen apart (the optimal schedules are nearly bang-bang between the ends).
    A quarter hour in both sets (ties near the median) stays at the demand; the day's last ``settle_steps`` are never
    dear, as the rule's. The features tell the agent, at each step, the action above which this quarter hour is traded
    cheap and dear (its place in the ranking on the action's scale; 5, the observation's limit, where it never is),
    since the observation's prices alone do not give the past quarter hours' ranks.
    """

    feature_names = ("rank_cheap_action", "rank_dear_action")

    def __init__(self, inner: SetpointActionMap, kind: str) -> None:
        from baselines.rule import RuleOptions

        if kind not in RANK_ACTIONS:
            raise ValueError(f"unknown rank action {kind!r}; valid: {', '.join(RANK_ACTIONS)}")
        self.inner, self.kind, self.rule = inner, kind, RuleOptions()
        self.n_actions = 2 if kind == "rank_ends" else 1
        self.cheap = self.dear = np.zeros(STEPS_PER_DAY, dtype=int)
        self.up = self.down = 0.0
        self.pairs = float(RANK_PAIRS)

    def reset(self, scenario: Scenario) -> None:
        from baselines.rule import largest_swing, rule_schedule

        self.inner.reset(scenario)
        self.cheap, self.dear = price_positions(scenario.forecast(0, STEPS_PER_DAY), self.rule.settle_steps)
        demand, lower, upper = self.inner.centre[0], self.inner.lower[0], self.inner.upper[0]
        if self.kind == "rank_ends":
            self.up, self.down = upper - demand, demand - lower
        else:
            self.up = self.down = largest_swing(self.inner.params, demand)
        if self.kind in ("rank_share", "rank_rule"):
            self.pairs = float(self.rule_pairs(rule_schedule(self.inner.params, scenario, self.rule)))

    def rule_pairs(self, schedule: np.ndarray) -> int:
        """The pairs the rule's ``schedule`` trades (its quarter hours above the demand)."""
        return int(np.count_nonzero(schedule > self.inner.centre[0]))

    def rule_action(self, schedule: np.ndarray) -> np.ndarray:
        """The constant action that plays the rule's ``schedule`` of this day: "rank_share" +1 (all the pairs that pay,
        −1 on a day without any), "rank_rule" 0 (−1 on a day without any), "rank_pairs" a count between P − 1 and P
        (exactly the P cheapest and dearest quarter hours); "rank_ends" has none (its swings are the range's ends, not
        the rule's)."""
        if self.kind == "rank_ends":
            raise ValueError("the rule's swing is not a rank_ends action")
        pairs = self.rule_pairs(schedule)
        if self.kind == "rank_share":
            return np.array([1.0 if pairs else -1.0], dtype=np.float32)
        if self.kind == "rank_rule":
            return np.array([0.0 if pairs else -1.0], dtype=np.float32)
        return np.array([max(-1.0, 2.0 * (pairs - 0.5) / self.pairs - 1.0)], dtype=np.float32)

    def counts(self, action: np.ndarray) -> tuple[float, float]:
        """(cheap, dear) quarter hours traded for an action: (a + 1) / 2 · N; "rank_rule" (1 + a) · P up to the
        rule's P pairs at 0, then on to all N = 48 at +1."""
        a = self.normalised(action)
        if self.kind == "rank_rule":
            counts = np.where(a <= 0.0, (1.0 + a) * self.pairs, self.pairs + a * (RANK_PAIRS - self.pairs))
        else:
            counts = (a + 1.0) / 2.0 * self.pairs
        return float(counts[0]), float(counts[-1])

    def setpoint(self, action: np.ndarray, step: int) -> float:
        cheap_count, dear_count = self.counts(action)
        cheap, dear = self.cheap[step] < cheap_count, self.dear[step] < dear_count
        demand = float(self.inner.centre[0])
        if cheap and not dear:
            return demand + self.up
        if dear and not cheap:
            return demand - self.down
        return demand

    def features(self, observation: Observation) -> np.ndarray:
        step = min(observation.step, STEPS_PER_DAY - 1)
        # Traded cheap iff cheap[step] < the action's count: the threshold is the action whose count is cheap[step].
        positions = np.array([self.cheap[step], self.dear[step]], dtype=float)
        if self.kind == "rank_rule":
            below = positions / self.pairs - 1.0 if self.pairs else np.zeros(2)
            above = (positions - self.pairs) / (RANK_PAIRS - self.pairs) if self.pairs < RANK_PAIRS else np.zeros(2)
            thresholds = np.where(positions < self.pairs, below, above)
            return np.where(positions < RANK_PAIRS, thresholds, SUITE_OBS_LIMIT)
        if self.pairs == 0:
            return np.full(2, SUITE_OBS_LIMIT)
        return np.minimum(2.0 * positions / self.pairs - 1.0, SUITE_OBS_LIMIT)

    def __call__(self, action: np.ndarray, observation: Observation) -> MappedAction:
        return self.inner.track(self.setpoint(action, observation.step), observation)
