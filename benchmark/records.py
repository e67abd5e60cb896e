"""What the store keeps: a finished cell, a finished training (as a worker hands it and as the store keeps it), a
trained policy, and a trajectory's columns.

Workers produce these records and the store writes and reads them; nothing here runs a plant or a solver, so the
read path (store, `show`, `list`, `export`, reports) imports no CasADi, Pyomo or torch.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from benchmark.plant.parameters import INPUT_NAMES

# Column order of a trajectory; the export contract of the README relies on these names.
TRAJECTORY_COLUMNS = (
    "step",
    "time_s",
    "price",
    *INPUT_NAMES,
    "xi_liq",
    "impurity_ppm",
    "dt_irc_k",
    "n_tank_mol",
    "f_tank_mol_s",
    "product_mol_s",
    "sump_holdup_mol",
    "p_comp_w",
    "p_liq_w",
    "p_tur_w",
    "p_net_w",
    "step_cost",
    "solve_time_s",
    "solver_status",
    "solver_failed",
    "solved",
)


@dataclass(frozen=True)
class CellRecord:
    """A finished cell as the runner hands it to the store."""

    cell_hash: str
    controller: str
    scenario: str
    scenario_hash: str
    seed: int
    config: Mapping[str, object]
    status: str
    error: str | None
    wall_time_s: float
    kpis: Mapping[str, float]
    trajectory: pd.DataFrame


@dataclass(frozen=True)
class TrainingRecord:
    """A finished training as the runner hands it to the store."""

    training_hash: str
    agent: str
    seed: int
    status: str  # "ok" | "failed"
    error: str | None
    algo: str
    policy: bytes  # SB3 zip of the shipped (best) checkpoint; b"" when failed
    meta: Mapping[str, Any]  # selection, scores, timings, the options it was trained with
    curve: pd.DataFrame  # one row per evaluation
    wall_time_s: float
    identity: Mapping[str, Any] = field(default_factory=dict)  # what training_hash is the hash of


@dataclass(frozen=True)
class StoredTraining:
    """A finished training exactly as the store keeps it, what `export --policies` writes and `import` reads back:
    the curve as its stored rows (not a frame, so nothing is re-typed on the way), when it was stored, its
    identity (None: stored before the store kept identities) and, for one imported from another store, where it
    came from (``origin``: the machine and code that trained it, when it was imported; None: trained here)."""

    training_hash: str
    controller: str
    seed: int
    algo: str
    policy: bytes
    meta: Mapping[str, Any]
    curve: list[dict[str, Any]]
    wall_time_s: float | None
    created_at: float
    identity: Mapping[str, Any] | None
    origin: Mapping[str, Any] | None


@dataclass(frozen=True)
class TrainedPolicy:
    """A policy a training cell produced: its algorithm, the SB3 zip, and the training's record (options it was
    trained with, checkpoint selection). ``training_hash`` is the training cell's identity."""

    training_hash: str
    algo: str
    policy: bytes
    meta: Mapping[str, Any] = field(default_factory=dict)
