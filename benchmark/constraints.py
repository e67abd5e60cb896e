"""The constraint table, defined once: scoring, rewards, MPC bounds and plots all read it from here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PathConstraint:
    """lower <= output <= upper on every interval; ``name`` is used in KPI column names (viol_<name>_*)."""

    name: str
    output: str
    lower: float
    upper: float
    unit: str
    source: str

    def violation(self, values) -> np.ndarray:
        """Distance outside [lower, upper] (0 inside), in the output's unit."""
        v = np.asarray(values, dtype=float)
        return np.maximum(self.lower - v, 0.0) + np.maximum(v - self.upper, 0.0)


PATH_CONSTRAINTS: tuple[PathConstraint, ...] = (
    PathConstraint("impurity", "impurity_ppm", 0.0, 1500.0, "ppm", "[SEED] Table 1"),
    PathConstraint("dt_irc", "dt_irc_k", 2.0, 5.0, "K", "[SEED] Table 1"),
    PathConstraint("tank", "n_tank_mol", 864_000.0, 3_456_000.0, "mol", "[SEED] Table 1"),
    # Plant safety: the seed names vessel holdup among its constraints; bounds 0.5-1.5 M_S0 (docs/plant.md §0.1).
    PathConstraint("sump", "sump_holdup_mol", 5_000.0, 15_000.0, "mol", "[EST] docs/plant.md §0.1"),
)
TERMINAL_TANK_MOL = 1_728_000.0  # [SEED] terminal constraint: tank holdup at the end of the day


def path_constraint(name: str) -> PathConstraint:
    for c in PATH_CONSTRAINTS:
        if c.name == name:
            return c
    raise ValueError(f"unknown constraint {name!r}; valid: {[c.name for c in PATH_CONSTRAINTS]}")
