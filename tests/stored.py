"""Writing trainings into a store the way the runner does, for tests that need stored curves and policies."""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

from benchmark.store import Store
from benchmark.training import TrainingRecord


def write_training(store: Store, run_id: str, agent: str, seed: int, curve: pd.DataFrame,
                   meta: Mapping[str, object] | None = None, policy: bytes = b"not a real policy",
                   algo: str = "TD3") -> TrainingRecord:
    """A finished training of (agent, seed) linked to the run, under a made-up training hash."""
    record = TrainingRecord(f"{run_id}-{agent}-{seed}", agent, seed, "ok", None, algo, policy, dict(meta or {}),
                            curve, float((meta or {}).get("wall_time_s", 1.0)))
    store.ensure_run(run_id, {}, replace_manifest=False)
    store.write_training(record, run_id)
    return record
