"""An action form's constant policies on a set of days: what an agent's action map scores with no learning at all
(e.g. `rank_share` +1, the price-rank rule, through direct RL's steady-state map), one JSON line per action.

    python scripts/constant_action.py --store results/benchmark.db --agent direct_rl \\
        --env '{"action": "rank_share", "terminal_guard": true}' --actions 1 0 -1 [--days default]

Capture is pooled over the days against the store's reference and bound cells of the same day content (as in
validation, `agents.validation.score_days`), each day's own capture beside it; the days default to the validation
days. A day without both cells in the store stops the script with its name.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from agents.actions import ActionMap, make_action_map
from agents.training import validation_scenarios
from agents.validation import score_days
from benchmark.controller import Action, Observation
from benchmark.executors import worker_init
from benchmark.plant import PlantParameters
from benchmark.scenarios import Scenario, resolve_scenarios
from benchmark.training import MissingReferences, stored_references


class ConstantAction:
    """A controller that plays one action of an action map all day."""

    name = "constant_action"

    def __init__(self, action_map: ActionMap, action: np.ndarray) -> None:
        self.action_map, self.action = action_map, action

    def reset(self, scenario: Scenario) -> None:
        self.action_map.reset(scenario)

    def act(self, observation: Observation) -> Action:
        mapped = self.action_map(self.action, observation)
        return Action(mapped.inputs, mapped.solver_status, mapped.solver_failed, stats=mapped.stats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", required=True)
    parser.add_argument("--agent", default="rl_lmpc")
    parser.add_argument("--env", default="{}", help="env options as JSON")
    parser.add_argument("--actions", type=float, nargs="+", required=True,
                        help="constant actions (one value each; a two-action map gets it twice)")
    parser.add_argument("--days", default="", help="a scenario set or day (default: the validation days)")
    args = parser.parse_args()
    worker_init()
    params = PlantParameters()
    days = resolve_scenarios(args.days) if args.days else validation_scenarios()
    try:
        references = stored_references(args.store, days)
    except MissingReferences as err:
        raise SystemExit(str(err)) from None
    env = json.loads(args.env)
    action_map = make_action_map(args.agent, params, None, env)
    for value in args.actions:
        action = np.full(action_map.n_actions, value)
        controller = ConstantAction(action_map, action)
        scores = [score_days(controller, params, [day], [ref]) for day, ref in zip(days, references, strict=True)]
        # Pooled as `score_days` pools: a day's saving is its opportunity times its capture; a failed day loses
        # the money at stake; a day without opportunity saves what its adjusted cost says.
        saved = sum(-ref.money_at_stake if score.failed_days else ref.reference_cost - score.cost
                    for score, ref in zip(scores, references, strict=True))
        opportunity = sum(ref.opportunity for ref in references)
        finished = [score for score in scores if not score.failed_days]
        print(json.dumps({
            "agent": args.agent, "env": env, "action": value, "days": args.days or "validation",
            "capture_pct": round(100.0 * saved / opportunity, 1) if opportunity > 0 else None,
            "violation_h": round(float(np.mean([s.violation_h for s in finished])), 2) if finished else None,
            "terminal_dev_pct": round(float(np.mean([s.terminal_dev_pct for s in finished])), 3) if finished else None,
            "failed_days": len(scores) - len(finished),
            "capture_by_day": {day.name: round(score.capture_pct, 1)
                               for day, ref, score in zip(days, references, scores, strict=True)
                               if ref.opportunity > 0}}), flush=True)


if __name__ == "__main__":
    main()
