"""Tables read from the store: the KPI table of a run (with gaps to eNMPC) and its exports."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from benchmark.metrics import EXTRA_KPI_COLUMNS, KPI_COLUMNS, add_gaps
from benchmark.store import Store

KEY_COLUMNS = ("controller", "scenario", "seed", "status")


def kpi_table(store: Store, run_id: str) -> pd.DataFrame:
    """One row per cell of the run: keys, the contract's KPI columns, then extras (suspicious, error, ...)."""
    cells = store.cells(run_id)
    for col in (*KPI_COLUMNS, *EXTRA_KPI_COLUMNS):
        if col not in cells:
            cells[col] = float("nan")
    table = add_gaps(cells) if len(cells) else cells.assign(suspicious=False)
    extras = [*EXTRA_KPI_COLUMNS, "suspicious", "wall_time_s", "error", "cell_hash"]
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
