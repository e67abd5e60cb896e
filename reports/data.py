"""A run as the report reads it: `ReportData`, loaded once from the result store, the controller roles of the
run's manifest, the policy meta as columns, and the choice of the day a report shows."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from benchmark.store import Store
from benchmark.tables import kpi_table


@dataclass(frozen=True)
class ReportData:
    """Everything a report reads from the store, loaded once."""

    store_path: str
    run_id: str
    manifest: dict
    table: pd.DataFrame  # kpi_table: one row per cell
    trajectories: pd.DataFrame  # one row per step of every cell of the run
    curves: pd.DataFrame  # learning curves
    policies: pd.DataFrame  # trained policies (meta as a JSON string)
    out_dir: str | None = None  # where `show` saves the figures' PNGs


def load_run(store_path: str | Path, run_id: str, out_dir: str | Path | None = None) -> ReportData:
    path = Path(store_path)
    if not path.exists():
        raise FileNotFoundError(f"no result store at {path}: run `python -m benchmark run` first")
    store = Store(path, read_only=True)
    return ReportData(
        store_path=str(path),
        run_id=run_id,
        manifest=store.manifest(run_id),
        table=kpi_table(store, run_id),
        trajectories=store.trajectories(run_id),
        curves=store.learning_curves(run_id),
        policies=store.policies(run_id),
        out_dir=str(out_dir) if out_dir is not None else None,
    )


def experiment_name(manifest: dict | None) -> str | None:
    """The name of a run's experiment (None when the manifest does not say)."""
    exp = (manifest or {}).get("experiment")
    return exp.get("name") if isinstance(exp, dict) else None


def experiment_role(exp: dict, role: str, default: str | None) -> str | None:
    """The controller a run's experiment names for ``role`` (a stored None: the run skipped it)."""
    spec = exp.get(role, default)
    return spec.get("name", default) if isinstance(spec, dict) else spec


def policy_metas(policies: pd.DataFrame | None) -> dict[tuple[str, int], dict]:
    """(controller, seed) -> the full policy meta (nested config included); unreadable meta gives {}."""
    out: dict[tuple[str, int], dict] = {}
    if policies is None or policies.empty:
        return out
    for _, row in policies.iterrows():
        try:
            meta = json.loads(row["meta"]) if isinstance(row["meta"], str) else dict(row["meta"] or {})
        except (TypeError, ValueError):
            meta = {}
        out[(str(row["controller"]), int(row["seed"]))] = meta
    return out


def policy_meta_frame(policies: pd.DataFrame) -> pd.DataFrame:
    """Policy meta as columns (scalar entries only: nested config dicts are kept out of tables)."""
    algos = {(str(r["controller"]), int(r["seed"])): r["algo"] for _, r in policies.iterrows()}
    rows = [{"controller": controller, "seed": seed, "algo": algos[(controller, seed)],
             **{k: v for k, v in meta.items() if isinstance(v, str | int | float | bool) or v is None}}
            for (controller, seed), meta in policy_metas(policies).items()]
    return pd.DataFrame(rows)


def price_spreads(trajectories: pd.DataFrame) -> pd.Series:
    """Daily price spread (max - min) of every scenario of the run, largest first."""
    if trajectories.empty:
        return pd.Series(dtype=float)
    prices = trajectories.groupby("scenario")["price"]
    spread = (prices.max() - prices.min()).rename("spread")
    return spread.sort_values(ascending=False, kind="stable")


def default_day(trajectories: pd.DataFrame) -> str | None:
    """The most volatile scenario of the run: the largest daily price spread (ties: the first by name)."""
    spreads = price_spreads(trajectories)
    if spreads.empty:
        return None
    best = spreads.max()
    return sorted(spreads[spreads == best].index)[0]


def resolve_day(
    scenarios: Iterable[str], day: str | None, trajectories: pd.DataFrame | None = None
) -> str | None:
    """The scenario a report shows: ``day`` (a scenario name or its unique date suffix) or the default."""
    names = sorted(set(scenarios))
    if day is None:
        return default_day(trajectories) if trajectories is not None else (names[0] if names else None)
    if day in names:
        return day
    matches = [n for n in names if n.rsplit("/", 1)[-1] == day]
    if len(matches) == 1:
        return matches[0]
    listed = ", ".join(names) or "none"
    why = "is ambiguous" if matches else "is not a scenario of this run"
    raise ValueError(f"day {day!r} {why}; the run's scenarios: {listed}")
