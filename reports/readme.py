"""The README's headline: a KPI table of a run and one figure, rewritten between markers."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.metrics import aggregate
from benchmark.store import Store
from benchmark.tables import kpi_table

START, END = "<!-- headline:start -->", "<!-- headline:end -->"
FIGURE = "fig_day_power.png"


def _interval(row: pd.Series, kpi: str) -> str:
    iqm, low, high = row[f"{kpi}_iqm"], row[f"{kpi}_ci_low"], row[f"{kpi}_ci_high"]
    if pd.isna(iqm):
        return "–"
    return f"{iqm:.2f} [{low:.2f}, {high:.2f}]"


def headline_table(store: Store, run_id: str) -> str:
    """Markdown table: per controller savings and gap (IQM [95 % CI]), violations, terminal deviation, compute."""
    table = kpi_table(store, run_id)
    agg = aggregate(table).set_index("controller")
    ok = table[table["status"] == "ok"]
    lines = [
        "| controller | cells | savings vs steady state [%] | gap to eNMPC [%] | violation time [h/day] "
        "| max \\|terminal dev\\| [%] | solver failures | median decision time [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for controller, cells in ok.groupby("controller"):
        viol_h = sum(cells[f"viol_{c.name}_time_s"].mean() for c in PATH_CONSTRAINTS) / 3600.0
        row = agg.loc[controller]
        lines.append(
            f"| {controller} | {len(cells)} | {_interval(row, 'savings_pct')} | {_interval(row, 'gap_pct')} "
            f"| {viol_h:.2f} | {cells['terminal_dev_pct'].abs().max():.3f} | {int(cells['solver_failures'].sum())} "
            f"| {1e3 * cells['solve_p50_s'].median():.2f} |"
        )
    failed = table[table["status"] != "ok"]
    if len(failed):
        lines.append(f"\n{len(failed)} cell(s) failed: see `python -m benchmark show {run_id}`.")
    return "\n".join(lines)


def update_readme(store_path: str, run_id: str, report_dir: Path, readme: Path, figure_dir: Path) -> None:
    """Replace the block between the headline markers of ``readme`` and copy the report's day figure."""
    text = readme.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{readme} has no {START} ... {END} block to update")
    figure_dir.mkdir(parents=True, exist_ok=True)
    source = report_dir / FIGURE
    figure_line = ""
    if source.exists():
        shutil.copyfile(source, figure_dir / "headline_day.png")
        rel = (figure_dir / "headline_day.png").relative_to(readme.parent)
        figure_line = f"\n\n![price, net power and production on the run's most volatile day]({rel})"
    store = Store(store_path)
    git = store.manifest(run_id).get("git") or "unknown revision"
    block = (
        f"{START}\nRun `{run_id}` ({git}); regenerate with `python -m benchmark report {run_id} --readme`. "
        "IQM across days and seeds with 95 % bootstrap confidence intervals.\n\n"
        f"{headline_table(store, run_id)}{figure_line}\n{END}"
    )
    head, rest = text.split(START, 1)
    readme.write_text(head + block + rest.split(END, 1)[1])
