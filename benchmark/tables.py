"""Tables read from the store: the KPI table of a run (with gaps to eNMPC) and its exports."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from benchmark.metrics import CELL_KPI_COLUMNS, EXTRA_KPI_COLUMNS, KPI_COLUMNS, REFERENCE_COLUMNS, derive_relative_kpis
from benchmark.store import Store

KEY_COLUMNS = ("controller", "scenario", "seed", "status")
# Which role cell's KPI fills which reference column of derive_relative_kpis.
_ROLE_COLUMNS = {("reference", "adjusted_cost"): "reference_cost", ("reference", "energy_mwh"): "reference_energy_mwh",
                 ("nominal", "adjusted_cost"): "nominal_cost", ("bound", "adjusted_cost"): "bound_cost",
                 ("reference", "cost"): "reference_electricity_cost"}


def references_table(store: Store, run_id: str) -> pd.DataFrame:
    """Per scenario_hash of the run: the reference's adjusted cost, energy and electricity cost, the nominal's and
    the bound's adjusted cost (NaN where a role cell is missing or failed)."""
    links = store.references(run_id)
    frame = pd.DataFrame(index=pd.Index(links["play_scenario_hash"].unique(), name="scenario_hash"),
                         columns=list(REFERENCE_COLUMNS), dtype=float)
    for (role, kpi), column in _ROLE_COLUMNS.items():
        rows = links[(links["role"] == role) & (links["status"] == "ok")] if len(links) else links
        if len(rows) and kpi in rows:
            frame.loc[rows["play_scenario_hash"].to_numpy(), column] = rows[kpi].to_numpy(dtype=float)
    return frame


def kpi_table(store: Store, run_id: str) -> pd.DataFrame:
    """One row per cell of the run: keys, the contract's KPI columns, then extras (references, suspicious, ...).

    Savings, capture and gap are derived here from the run's reference cells, never read from a cell.
    """
    cells = store.cells(run_id)
    for col in CELL_KPI_COLUMNS:
        if col not in cells:
            cells[col] = float("nan")
    table = derive_relative_kpis(cells, references_table(store, run_id))
    extras = [*EXTRA_KPI_COLUMNS, *REFERENCE_COLUMNS, "suspicious", "wall_time_s", "error", "cell_hash"]
    return table.loc[:, [*KEY_COLUMNS, *KPI_COLUMNS, *extras]].reset_index(drop=True)


def export_run(store: Store, run_id: str, directory: str | Path, fmt: str = "csv") -> list[Path]:
    """Write kpis, trajectories and learning curves of a run as CSV or Parquet files."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"unknown export format {fmt!r}; use csv or parquet")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    frames = {
        "kpis": kpi_table(store, run_id),
        "trajectories": store.trajectories(run_id),
        "learning_curves": store.learning_curves(run_id),
    }
    written = []
    for name, frame in frames.items():
        path = out / f"{name}.{fmt}"
        if fmt == "csv":
            frame.to_csv(path, index=False)
        else:
            frame.to_parquet(path, index=False)
        written.append(path)
    return written
