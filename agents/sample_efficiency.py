"""Sample efficiency of a learning curve: the first evaluation at which the rolling mean of three consecutive
evaluations reaches a capture level (50 %, 80 %); a seed that never gets there is counted at the budget and
flagged censored, never dropped. NumPy and pandas only, so reports read curves without loading torch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

CAPTURE_LEVELS = (50.0, 80.0)
ROLLING_EVALUATIONS = 3


def steps_to_fraction(timesteps: Sequence[float], captures: Sequence[float], level_pct: float, budget: float,
                      window: int = ROLLING_EVALUATIONS) -> tuple[float, bool]:
    """(steps, censored): the first timestep at which the rolling mean of ``window`` consecutive evaluations
    (the current and the previous ones) reaches ``level_pct`` capture; (budget, True) if it never does."""
    t = np.asarray(timesteps, dtype=float)
    c = np.asarray(captures, dtype=float)
    if t.shape != c.shape or t.size == 0:
        raise ValueError(f"timesteps and captures must be non-empty and of equal length, got {t.shape}, {c.shape}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    rolling = pd.Series(c).rolling(window, min_periods=window).mean().to_numpy()
    reached = np.flatnonzero(rolling >= level_pct)
    return (float(t[reached[0]]), False) if reached.size else (float(budget), True)


def sample_efficiency(curve: pd.DataFrame, budget: float, levels: Sequence[float] = CAPTURE_LEVELS
                      ) -> dict[str, float | bool]:
    """Steps to each capture level (`steps_to_fraction`) over the checkpoint candidates (evaluations after
    learning_starts: an untrained policy's score says nothing about learning), with its censored flag."""
    if "candidate" in curve:
        curve = curve[curve["candidate"].astype(bool)]
    out: dict[str, float | bool] = {}
    for level in levels:
        if curve.empty:
            steps, censored = float(budget), True
        else:
            steps, censored = steps_to_fraction(curve["timesteps"], curve["eval_capture_pct"], level, budget)
        out[f"steps_to_{level:g}"] = steps
        out[f"steps_to_{level:g}_censored"] = censored
    return out
