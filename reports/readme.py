"""The README's headline: a capture-led table of a run, its column legend and one figure, between markers."""

from __future__ import annotations

import shutil
from pathlib import Path

from benchmark.store import Store
from benchmark.tables import kpi_table
from reports.capture import controller_summary, interval_text, number_text, roles_sentence

START, END = "<!-- headline:start -->", "<!-- headline:end -->"
FIGURE = "fig_day_power.png"

# (header, what the column is): one legend line per column under the table.
HEADLINE_COLUMNS = (
    ("controller", "the controller's registered name."),
    ("days", "price days with at least one finished cell of the controller."),
    (
        "capture IQM [95 % CI] (%)",
        "share of the bound's saving over the reference that the controller realised (reference 0 %, bound "
        "100 %), on days with opportunity only: interquartile mean across days of the per-day seed means, with "
        "a stratified bootstrap 95 % CI over days and seeds, or (n < 10) instead of a CI when fewer than 10 "
        "days have a capture; – when no day has one (no bound, or no opportunity).",
    ),
    (
        "pooled savings vs economic steady state (%)",
        "Σ over days of (reference cost − cost) / Σ over days of (reference energy × mean |price|): the share "
        "of the money at stake that was saved; costs are adjusted for the tank's end-of-day inventory.",
    ),
    (
        "savings vs nominal (%)",
        "IQM across days of the saving against the steady state at the seed paper's nominal point, on the same "
        "scale (reference energy × mean |price|).",
    ),
    (
        "days with opportunity",
        "days on which the bound saves at least max(1 currency unit, 0.5 % of the money at stake), of the "
        "controller's days; capture is undefined on the others.",
    ),
    ("violation time (h/day)", "time any path constraint is violated (beyond 0.1 % of its range), mean per day."),
    ("max |terminal tank dev| (%)", "largest end-of-day deviation of the product tank from its target, over cells."),
    (
        "|terminal sump dev| (mol)",
        "largest end-of-day deviation of the column sump holdup from where the day started, over cells.",
    ),
    ("solver failures", "decisions whose optimiser failed, summed over the controller's cells."),
    (
        "median decision time over solves (ms)",
        "median wall time of act() over the decisions that solved something (look-ups of a stored plan excluded).",
    ),
)


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def headline_table(store: Store, run_id: str) -> str:
    """Markdown: the per-controller table of HEADLINE_COLUMNS, then one legend line per column."""
    table = kpi_table(store, run_id)
    summary = controller_summary(table, store.trajectories(run_id))
    headers = [h for h, _ in HEADLINE_COLUMNS]
    lines = ["| " + " | ".join(_escape(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    for controller, s in summary.iterrows():
        cells = (
            str(controller),
            str(int(s["days"])),
            interval_text(s, "capture_pct", 1),
            number_text(s["pooled_savings_pct"], 2),
            number_text(s["savings_vs_nominal_pct_iqm"], 2),
            f"{int(s['days_with_opportunity'])} / {int(s['days'])}",
            number_text(s["violation_h_per_day"], 2),
            number_text(s["max_abs_terminal_dev_pct"], 3),
            number_text(s["max_abs_sump_dev_mol"], 1),
            str(int(s["solver_failures"])),
            number_text(s["median_solve_ms"], 2),
        )
        lines.append("| " + " | ".join(_escape(c) for c in cells) + " |")
    lines.append("")
    lines += [f"- **{_escape(h)}**: {text}" for h, text in HEADLINE_COLUMNS]
    failed = table[table["status"] != "ok"]
    if len(failed):
        lines.append(f"\n{len(failed)} cell(s) failed: see `python -m benchmark show {run_id}`.")
    suspicious = table.loc[(table["status"] == "ok") & table["suspicious"].astype(bool), "scenario"].nunique()
    if suspicious:
        lines.append(
            f"\n{suspicious} day(s) flagged suspicious: a controller beat the bound there (see the report)."
        )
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
    manifest = store.manifest(run_id)
    git = manifest.get("git") or "unknown revision"
    block = (
        f"{START}\nRun `{run_id}` ({git}); regenerate with `python -m benchmark report {run_id} --readme`. "
        f"{roles_sentence(manifest, kpi_table(store, run_id))} "
        "Statistics across days of the per-day seed means.\n\n"
        f"{headline_table(store, run_id)}{figure_line}\n{END}"
    )
    head, rest = text.split(START, 1)
    readme.write_text(head + block + rest.split(END, 1)[1])
