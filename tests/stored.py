"""Helpers of the tests that need stored trainings or a short real RL experiment."""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

from benchmark.records import TrainingRecord
from benchmark.store import Store


def write_training(store: Store, run_id: str, agent: str, seed: int, curve: pd.DataFrame,
                   meta: Mapping[str, object] | None = None, policy: bytes = b"not a real policy",
                   algo: str = "TD3") -> TrainingRecord:
    """A finished training of (agent, seed) linked to the run, under a made-up training hash."""
    record = TrainingRecord(f"{run_id}-{agent}-{seed}", agent, seed, "ok", None, algo, policy, dict(meta or {}),
                            curve, float((meta or {}).get("wall_time_s", 1.0)))
    store.ensure_run(run_id, {}, replace_manifest=False)
    store.write_training(record, run_id)
    return record


def short_training(agent: str = "direct_rl", steps: int = 200, eval_every: int = 50,
                   learning_starts: int | None = 100, **kwargs) -> dict:
    """Keyword arguments of `agents.training.train` for a short training: one validation day, no eNMPC bound."""
    algo_kwargs = {"learning_starts": learning_starts} if learning_starts is not None else None
    return {"agent": agent, "steps": steps, "eval_every": eval_every, "algo_kwargs": algo_kwargs, "bound": False,
            "progress": False, **kwargs}


def short_rl_experiment(name: str, steps: int, eval_every: int, controllers: tuple[str, ...]) -> str:
    """An experiment file's text: one test day, seeds 0 and 1, no bound, a short TD3 training on one 2023 day
    validated on another."""
    tables = "\n".join(f"[controllers.{c}]" for c in controllers)
    return (f'name = "{name}"\nscenarios = ["epex_da/2024-03-10"]\nseeds = [0, 1]\n[bound]\ncontroller = "none"\n'
            f"[training]\nsteps = {steps}\neval_every = {eval_every}\nbound = false\n"
            'train_days = "epex_da/2023-03-01"\nvalidation_days = "epex_da/2023-03-02"\n'
            f"algo_kwargs = {{ learning_starts = 100 }}\n{tables}\n")

