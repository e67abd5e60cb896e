"""One lever of the RL study on the validation days: train a variant for its seeds and print each seed's best and
final validation capture (against the eNMPC bound stored in a result store), one JSON line per seed.

    python scripts/rl_study.py --store results/benchmark.db --name levels5_qrdqn --algo QRDQN \\
        --env '{"action": "levels", "levels": 5}' --seeds 0 1 2 --steps 10000 >> study.jsonl

The references (steady state and bound of every validation day) are read from the store's cells of the same
day content, so a study costs trainings only; a day without both cells there stops the study with its name.
"""

from __future__ import annotations

import argparse
import json
import time

from agents.training import train, validation_scenarios
from benchmark.executors import worker_init
from benchmark.training import MissingReferences, stored_references


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", required=True)
    parser.add_argument("--name", required=True, help="the lever's label in the output")
    parser.add_argument("--agent", default="rl_lmpc")
    parser.add_argument("--algo", default="TD3")
    parser.add_argument("--env", default="{}", help="env options as JSON")
    parser.add_argument("--algo-kwargs", default="{}", help="SB3 keyword arguments as JSON")
    parser.add_argument("--reward", default="{}", help="reward options as JSON (agents.rewards)")
    parser.add_argument("--demonstrations", default="{}", help="demonstration options as JSON (days, epsilon, share)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=10_000)
    args = parser.parse_args()
    worker_init()  # trained as a run's worker trains
    days = validation_scenarios()
    try:
        references = stored_references(args.store, days)
    except MissingReferences as err:
        raise SystemExit(str(err)) from None
    env, algo_kwargs, demonstrations, reward = (json.loads(text) for text in (args.env, args.algo_kwargs,
                                                                              args.demonstrations, args.reward))
    for seed in args.seeds:
        started = time.perf_counter()
        result = train(args.agent, args.algo, args.steps, seed, eval_scenarios=days, references=references,
                       env_options=env, algo_kwargs=algo_kwargs, demonstrations=demonstrations, reward=reward or None,
                       progress=False)
        curve = result.curve
        print(json.dumps({
            "lever": args.name, "agent": args.agent, "algo": result.algo, "env": env,
            "algo_kwargs": algo_kwargs, "demonstrations": demonstrations, "reward": reward,
            "seed": seed, "steps": args.steps,
            "best_capture_pct": round(result.best_score, 2), "best_at": result.best_timesteps,
            "final_capture_pct": round(result.final_score, 2),
            "curve": [round(v, 1) for v in curve["eval_capture_pct"]],
            # The agent's own objective beside the score: a falling return says the learning fails, a rising
            # one with a falling capture that the reward and the scorer disagree.
            "return_curve": [round(v, 3) for v in curve["eval_return"]],
            "terminal_dev_pct_curve": [round(v, 2) for v in curve["eval_terminal_dev_pct"]],  # mean |dev| a day
            "violation_h_curve": [round(v, 2) for v in curve["eval_violation_h"]],  # mean a day, all constraints
            "wall_s": round(time.perf_counter() - started, 1), "eval_s": round(result.eval_time_s, 1),
        }), flush=True)


if __name__ == "__main__":
    main()
