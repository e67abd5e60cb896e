"""Learning-curve statistics that the learning-curve figure and the sample-efficiency tables share: whether a
column holds values, which evaluations may be shipped as checkpoints, and the IQM across seeds with its
bootstrap band."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from benchmark.metrics import iqm_interval

CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000


def has_values(frame: pd.DataFrame, column: str) -> bool:
    return column in frame and bool(pd.to_numeric(frame[column], errors="coerce").notna().any())


def candidate_flags(data: pd.DataFrame) -> np.ndarray | None:
    """Per row: may the evaluation be shipped as checkpoint (after learning_starts)? None if not recorded."""
    if "candidate" not in data or data["candidate"].isna().all():
        return None
    return np.array([True if pd.isna(v) else bool(v) for v in data["candidate"]], dtype=bool)


def iqm_with_ci(
    values: Sequence[float],
    confidence: float = CONFIDENCE,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(IQM, low, high) across seeds: a percentile bootstrap of the interquartile mean.

    `benchmark.metrics.iqm_interval` (vectorised over resamples, so one interval per evaluation point is cheap).
    Fewer than two values give NaN bounds (no spread to resample).
    """
    v = np.asarray(values, dtype=float)
    if not np.isfinite(v).any():
        return math.nan, math.nan, math.nan
    return iqm_interval(v, confidence, n_resamples, seed)


def curve_band(curves: pd.DataFrame, column: str = "eval_return") -> pd.DataFrame:
    """Per controller and timestep: IQM across seeds, its 95 % bootstrap band and the number of seeds."""
    rows = []
    for (controller, steps), group in curves.groupby(["controller", "timesteps"], sort=True):
        centre, low, high = iqm_with_ci(group[column].to_numpy(dtype=float))
        rows.append(
            {
                "controller": controller,
                "timesteps": steps,
                "iqm": centre,
                "low": low,
                "high": high,
                "seeds": int(group["seed"].nunique()),
            }
        )
    return pd.DataFrame(rows, columns=["controller", "timesteps", "iqm", "low", "high", "seeds"])
