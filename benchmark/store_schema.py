"""The result store's SQLite schema and how values cross into and out of it (`benchmark.store`)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable

import numpy as np
import pandas as pd

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    created_at REAL NOT NULL,
    manifest TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS results (
    cell_hash TEXT PRIMARY KEY,
    controller TEXT NOT NULL,
    scenario TEXT NOT NULL,
    scenario_hash TEXT NOT NULL,
    seed INTEGER NOT NULL,
    config TEXT NOT NULL,
    status TEXT NOT NULL,
    error TEXT,
    wall_time_s REAL,
    kpis TEXT NOT NULL,
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS run_cells (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    cell_hash TEXT NOT NULL REFERENCES results(cell_hash),
    added_at REAL NOT NULL,
    PRIMARY KEY (run_id, cell_hash)
);
CREATE TABLE IF NOT EXISTS run_superseded (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    cell_hash TEXT NOT NULL REFERENCES results(cell_hash),
    replaced_by TEXT NOT NULL REFERENCES results(cell_hash),
    replaced_at REAL NOT NULL,
    PRIMARY KEY (run_id, cell_hash)
);
CREATE TABLE IF NOT EXISTS run_references (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    scenario_hash TEXT NOT NULL,
    role TEXT NOT NULL,
    cell_hash TEXT NOT NULL REFERENCES results(cell_hash),
    PRIMARY KEY (run_id, scenario_hash, role)
);
CREATE TABLE IF NOT EXISTS trajectories (
    cell_hash TEXT NOT NULL REFERENCES results(cell_hash),
    {trajectory_columns},
    PRIMARY KEY (cell_hash, step)
);
CREATE TABLE IF NOT EXISTS trainings (
    training_hash TEXT PRIMARY KEY,
    controller TEXT NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL,
    error TEXT,
    algo TEXT NOT NULL,
    policy BLOB NOT NULL,
    meta TEXT NOT NULL,
    curve TEXT NOT NULL,
    wall_time_s REAL,
    created_at REAL NOT NULL,
    identity TEXT,
    origin TEXT
);
CREATE TABLE IF NOT EXISTS run_trainings (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    controller TEXT NOT NULL,
    seed INTEGER NOT NULL,
    training_hash TEXT NOT NULL REFERENCES trainings(training_hash),
    added_at REAL NOT NULL,
    PRIMARY KEY (run_id, controller, seed)
);
"""


# Columns of `trainings` that stores made by older versions lack (added to those on opening them for writing, NULL
# for their rows): what the training hash is the hash of, and where an imported training was trained.
TRAINING_COLUMNS_ADDED = ("identity", "origin")


def column_type(name: str) -> str:
    if name in ("step", "solver_failed", "solved"):
        return f"{name} INTEGER"
    if name == "solver_status":
        return f"{name} TEXT"
    return f"{name} REAL"


# Membership in a set of hashes passed as one JSON array: any number of them, one bound parameter.
ANY = "(SELECT value FROM json_each(?))"


def json_list(hashes: Iterable[str]) -> str:
    return json.dumps(sorted(set(hashes)))


def finite_or_none(v: object) -> object:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def curve_frame(text: str) -> pd.DataFrame:
    """A stored curve as a frame; a column of nulls only is a float column of NaN, as it was written."""
    frame = pd.DataFrame(json.loads(text))
    for column in frame.columns:
        if frame[column].isna().all():
            frame[column] = np.nan
    return frame


def sql_value(v: object) -> object:
    if isinstance(v, np.generic):
        return v.item()
    return v
