"""The README's headline: a capture-led table of a run, its column legend and one figure, between markers."""

from __future__ import annotations

import html
import shutil
from pathlib import Path

from benchmark.store import Store
from benchmark.tables import kpi_table
from reports.against_rule import RULE_CONTROLLER, against_rule_markdown, rule_comparison
from reports.budgets import budget_markdown
from reports.capture import controller_summary, interval_text, number_text, roles_sentence
from reports.data import experiment_name, policy_metas
from reports.display import md_code
from reports.seed_claims import claims_markdown, claims_table, is_seed_experiment

START, END = "<!-- headline:start -->", "<!-- headline:end -->"
# The seed protocol's run (`benchmark/experiments/seed.toml`) fills its own block instead of the headline.
SEED_START, SEED_END = "<!-- seed-claims:start -->", "<!-- seed-claims:end -->"
SEED_HEADING = "## The seed paper's protocol"
SEED_COMMANDS = (
    "`python -m benchmark run --experiment seed --all --run-id seed` then `python -m benchmark report seed --readme`"
)
# The training-budget profile's run (`benchmark/experiments/curve.toml`) fills its own block too.
CURVE_EXPERIMENT = "curve"
CURVE_START, CURVE_END = "<!-- budgets:start -->", "<!-- budgets:end -->"
CURVE_HEADING = "## Capture against the training budget"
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
        "days have a capture; – when no day has one (no bound, or no opportunity). Costs are adjusted for the "
        "end-of-day inventories of the tank and the sump, valued as the bound values them in its objective, so "
        "capture cannot exceed 100 % beyond solver tolerance.",
    ),
    (
        "pooled savings vs economic steady state (%)",
        "Σ over days of (reference cost − cost) / Σ over days of (reference energy × mean |price|): the share "
        "of the money at stake that was saved; costs are adjusted for the end-of-day inventories.",
    ),
    (
        "of it electricity (%)",
        "the part of the pooled saving paid by the day's electricity: Σ (reference electricity − electricity) "
        "on the same scale.",
    ),
    (
        "of it inventory (%)",
        "the rest: what the end-of-day tank and sump inventories were valued at (a surplus credited, a "
        "shortfall charged), on the same scale.",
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
            html.escape(str(controller), quote=False),  # a user's controller name: its HTML stays text
            str(int(s["days"])),
            interval_text(s, "capture_pct", 1),
            number_text(s["pooled_savings_pct"], 2),
            number_text(s["pooled_electricity_pct"], 2),
            number_text(s["pooled_inventory_pct"], 2),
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
    against = against_rule_markdown(rule_comparison(table, policy_metas(store.policies(run_id))))
    if against:
        lines += ["", f"Against the price-rank rule ({md_code(RULE_CONTROLLER)}) on the same days (the demonstrator "
                  "of agents trained with demonstrations): gain in capture points, IQM across days [95 % CI], and "
                  "the probability of beating the rule on a day [95 % CI].", "", against]
    failed = table[table["status"] != "ok"]
    if len(failed):
        lines.append(f"\n{len(failed)} cell(s) failed: see {md_code(f'python -m benchmark show {run_id}')}.")
    suspicious = table.loc[(table["status"] == "ok") & table["suspicious"].astype(bool), "scenario"].nunique()
    if suspicious:
        lines.append(
            f"\n{suspicious} day(s) flagged suspicious: a controller beat the bound there (see the report)."
        )
    return "\n".join(lines)


def replace_block(text: str, start: str, end: str, content: str, heading: str | None = None) -> str:
    """``text`` with what lies between the markers ``start`` and ``end`` replaced by ``content``.

    Without both markers: appends ``heading`` and the marked block at the end, or raises ValueError when no
    heading is given."""
    block = f"{start}\n{content}\n{end}"
    if start in text and end in text and text.index(start) < text.index(end):
        head, rest = text.split(start, 1)
        return head + block + rest.split(end, 1)[1]
    if heading is None:
        raise ValueError(f"no {start} ... {end} block to update")
    return text.rstrip("\n") + f"\n\n{heading}\n\n{block}\n"


def seed_claims_block(store: Store, run_id: str) -> str:
    """Markdown: where the claims come from (run, commit, how to regenerate), then the claims table."""
    git = store.manifest(run_id).get("git") or "unknown revision"
    claims = claims_table(kpi_table(store, run_id), store.learning_curves(run_id))
    return (
        f"Run `{run_id}` ({git}) of the seed protocol (`benchmark/experiments/seed.toml`); regenerate with "
        f"{SEED_COMMANDS}. Means across seeds with the per-seed range (convergence: median and range); definitions "
        f"in `reports/seed_claims.py`.\n\n{claims_markdown(claims)}"
    )


def budgets_block(store: Store, run_id: str) -> str:
    """Markdown: where the budget table comes from (run, commit, how to regenerate), then the table."""
    git = store.manifest(run_id).get("git") or "unknown revision"
    table = (budget_markdown(kpi_table(store, run_id), policy_metas(store.policies(run_id)))
             or "No agent of this run was trained at two budgets.")
    return (
        f"Run `{run_id}` ({git}) of the training-budget profile (`benchmark/experiments/curve.toml`); regenerate "
        f"with `python -m benchmark run --experiment curve --run-id {run_id}` then `python -m benchmark report "
        f"{run_id} --readme`. Capture on the run's days (IQM across days of the per-day seed means, stratified "
        f"bootstrap 95 % CI); definitions in `reports/budgets.py`.\n\n{table}"
    )


def update_readme(store_path: str, run_id: str, report_dir: Path, readme: Path, figure_dir: Path) -> None:
    """Replace the block between the headline markers of ``readme`` and copy the report's day figure.

    A run of the seed protocol (experiment "seed") leaves the headline alone and replaces the block between the
    seed-claims markers with its claims table instead (appending the section with the markers when they are
    missing); a run of the training-budget profile (experiment "curve") likewise fills the budgets block."""
    text = readme.read_text()
    store = Store(store_path, read_only=True)
    manifest = store.manifest(run_id)
    if is_seed_experiment(manifest):
        readme.write_text(replace_block(text, SEED_START, SEED_END, seed_claims_block(store, run_id), SEED_HEADING))
        return
    if experiment_name(manifest) == CURVE_EXPERIMENT:
        readme.write_text(replace_block(text, CURVE_START, CURVE_END, budgets_block(store, run_id), CURVE_HEADING))
        return
    if START not in text or END not in text:
        raise ValueError(f"{readme} has no {START} ... {END} block to update")
    figure_dir.mkdir(parents=True, exist_ok=True)
    source = report_dir / FIGURE
    figure_line = ""
    if source.exists():
        shutil.copyfile(source, figure_dir / "headline_day.png")
        rel = (figure_dir / "headline_day.png").relative_to(readme.parent)
        figure_line = f"\n\n![price, net power and production on the run's most volatile day]({rel})"
    git = manifest.get("git") or "unknown revision"
    content = (
        f"Run `{run_id}` ({git}); regenerate with `python -m benchmark report {run_id} --readme`. "
        f"{roles_sentence(manifest, kpi_table(store, run_id))} "
        "Statistics across days of the per-day seed means.\n\n"
        f"{headline_table(store, run_id)}{figure_line}"
    )
    readme.write_text(replace_block(text, START, END, content))
