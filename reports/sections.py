"""The report's sections between the capture lead (`reports.capture`) and the seed claims
(`reports.seed_claims`): each ``*_section`` function turns a `ReportData` into the items one notebook cell shows
(markdown, styled tables, named figures), so everything a report shows can be tested without a kernel."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from datetime import UTC, datetime

import pandas as pd

from benchmark.experiment import BOUND_CONTROLLER
from reports.budgets import budget_items
from reports.data import ReportData, experiment_role, price_spreads
from reports.display import Item, NamedFigure, md_code, md_text
from reports.fig_compute import compute_figure
from reports.fig_days import day_constraints_figure, day_power_figure
from reports.fig_learning import learning_curve_figure
from reports.style import currency_of, escaped_style, styled
from reports.tables import (
    decision_times,
    kpi_summary,
    sample_efficiency_seeds,
    sample_efficiency_table,
    savings_pivot,
    steps_levels,
    suspicious_days,
    training_costs,
)


def _fmt_time(epoch: object) -> str:
    try:
        return datetime.fromtimestamp(float(epoch), tz=UTC).strftime("%Y-%m-%d %H:%M UTC")
    except (TypeError, ValueError, OverflowError):
        return "unknown"


def header_section(data: ReportData) -> list[Item]:
    m, table = data.manifest, data.table
    exp = m.get("experiment", {}) if isinstance(m.get("experiment"), dict) else {}
    controllers = exp.get("controllers", [])
    names = [c.get("name", "?") if isinstance(c, dict) else str(c) for c in controllers]
    machine = m.get("machine", {}) or {}
    n_ok = int((table["status"] == "ok").sum()) if len(table) else 0
    lines = [
        f"**Run** {md_code(data.run_id)} in {md_code(data.store_path)}, started {_fmt_time(m.get('started_at'))}.",
        "",
        f"- experiment: {md_code(exp.get('name', '?'))}; controllers: {', '.join(md_code(n) for n in names) or '?'}; "
        f"scenario sets: {', '.join(md_text(s) for s in exp.get('scenarios', [])) or '?'}; "
        f"seeds: {md_text(exp.get('seeds', '?'))}; forecast: {md_text(exp.get('forecast', '?'))}",
        f"- cells: **{len(table)}** ({n_ok} ok, {len(table) - n_ok} failed) on "
        f"{table['scenario'].nunique() if len(table) else 0} days",
        f"- reference: {md_code(experiment_role(exp, 'reference', 'steady_state'))} (operating point "
        f"{md_text(exp.get('operating_point', '?'))}); bound: "
        f"{md_code(experiment_role(exp, 'bound', BOUND_CONTROLLER) or 'none')}",
        f"- code version {md_code(m.get('code_version', '?'))}, git revision {md_code(m.get('git') or 'unknown')}",
        f"- machine: {md_text(machine.get('cpu_model') or '?')} ({md_text(machine.get('cpus', '?'))} CPUs; "
        f"{md_text(', '.join(machine.get('simd') or []) or 'vector extensions not recorded')}; torch kernels "
        f"{md_text(machine.get('torch_cpu_capability') or '?')}), {md_text(machine.get('platform', '?'))}, "
        f"Python {md_text(machine.get('python', '?'))}; "
        f"executor {md_code(m.get('executor', '?'))} with {md_text(m.get('jobs', '?'))} job(s)",
        f"- solvers: {', '.join(f'{md_text(k)}: {md_text(v)}' for k, v in (m.get('solvers') or {}).items()) or '?'}",
        f"- this report was executed by Python {sys.version.split()[0]} at {md_code(sys.executable)}",
    ]
    items: list[Item] = ["\n".join(lines)]
    versions = m.get("versions") or {}
    if versions:
        frame = pd.DataFrame([versions], index=["version"]).fillna("–")
        items.append(escaped_style(frame).set_caption("Package versions of the run"))
    failed = table[table["status"] != "ok"] if len(table) else table
    if len(failed):
        errors = failed.loc[:, ["controller", "scenario", "seed", "status", "error"]].reset_index(drop=True)
        errors["error"] = errors["error"].fillna("").str.slice(0, 300)
        items.append(
            escaped_style(errors).set_caption(f"Failed cells ({len(failed)})")
            .hide(axis="index")
            .set_properties(subset=["error"], **{"text-align": "left"})
        )
    else:
        items.append("No failed cells.")
    return items


def learning_curves_section(data: ReportData) -> list[Item]:
    result = learning_curve_figure(data.curves, data.table, data.policies)
    if result is None:
        return [
            f"No RL learning curves in this run: run "
            f"{md_code(f'python -m benchmark train --agent direct_rl --run-id {data.run_id}')} (or `--agent "
            "rl_lmpc`) to train agents and store their curves."
        ]
    fig, notes = result
    return [NamedFigure("learning_curves", fig), "\n".join(f"- {n}" for n in notes), *budget_items(data)]


def _no_day(data: ReportData) -> str:
    return (
        f"No trajectories in run {md_code(data.run_id)}, so there is no day to show: run "
        f"{md_code(f'python -m benchmark run --run-id {data.run_id} --controller ...')} first."
    )


def day_power_section(data: ReportData, day: str | None) -> list[Item]:
    if day is None:
        return [_no_day(data)]
    spread = price_spreads(data.trajectories).get(day, math.nan)
    fig = day_power_figure(data.trajectories, day, currency_of(data.trajectories["scenario"]), data.table)
    if fig is None:
        return [f"No trajectories for day {md_code(day)} in this run."]
    return [
        f"Day **{md_text(day)}** (daily price spread {spread:.1f} {md_text(currency_of([day]))}/MWh).",
        NamedFigure("day_power", fig),
    ]


def day_constraints_section(data: ReportData, day: str | None) -> list[Item]:
    if day is None:
        return [_no_day(data)]
    fig = day_constraints_figure(data.trajectories, day, data.table)
    if fig is None:
        return [f"No trajectories for day {md_code(day)} in this run."]
    return [NamedFigure("day_constraints", fig)]


def kpi_section(data: ReportData) -> list[Item]:
    currency = currency_of(data.table["scenario"]) if len(data.table) else "currency"
    summary = kpi_summary(data.table, currency)
    if summary.empty:
        return ["No finished (ok) cells in this run, so there are no KPIs to show."]
    items: list[Item] = [
        styled(
            summary,
            "KPIs per controller across the run's days: IQM [95 % CI] (CI only with at least 10 days); "
            "violations, terminal deviations: mean per day",
            precision=3,
        )
    ]
    pivot = savings_pivot(data.table)
    items.append(
        styled(
            pivot,
            f"Savings vs the economic steady state [%] per day (mean over seeds) and the day's opportunity "
            f"[{currency}]; red rows: suspicious days (a controller beat the bound)",
            precision=2,
            highlight="suspicious",
        )
    )
    beaten = suspicious_days(data.table)
    if beaten.empty:
        has_bound = bool(data.table["bound_cost"].notna().any())
        items.append(
            "No suspicious days: no controller beat the bound."
            if has_bound
            else "No perfect-information bound (eNMPC) in this run: capture is undefined, and suspicious days "
            "(beating the bound) cannot be checked."
        )
    else:
        items.append(
            styled(
                beaten,
                "Suspicious days: these cells beat the bound (a poor local optimum of its NLP, "
                "or a model/plant difference was exploited)",
                precision=2,
            ).hide(axis="index")
        )
    return items


def compute_section(data: ReportData) -> list[Item]:
    times = decision_times(data.trajectories)
    training = training_costs(data.policies, data.curves)
    if times.empty:
        items: list[Item] = ["No trajectories in this run, so there are no decision times to show."]
    else:
        items = [
            NamedFigure("compute", compute_figure(data.trajectories, training)),
            styled(times, "Decision time per controller (wall time of act())", precision=3),
        ]
    if training.empty:
        items.append(
            "No RL training records in this run (no stored policies or learning curves with "
            "`wall_time_s`), so there is no training cost to show."
        )
    else:
        items.append(
            styled(training.reset_index(drop=True), "Training cost of the RL agents [s]", precision=1).hide(
                axis="index"
            )
        )
    return items + sample_efficiency_items(data.policies, data.curves)


def _whole_steps(seeds: pd.DataFrame, levels: Sequence[str]) -> pd.DataFrame:
    """Step counts as integers for display (they are always finite: a censored seed sits at its budget)."""
    columns = ["budget", *(f"steps_to_{lv}" for lv in levels)]
    return seeds.astype(dict.fromkeys(columns, int))


CENSORING_NOTE = (
    "Steps to a capture level: the first validation evaluation at which the mean of {window} consecutive "
    "evaluations reaches it. A seed that never gets there is *censored*: it is counted at its step budget (so an "
    "IQM with censored seeds is a lower bound) and shown in the censored columns, never dropped."
)


def sample_efficiency_items(policies: pd.DataFrame, curves: pd.DataFrame) -> list[Item]:
    """The sample-efficiency tables of the compute section (nothing when there are no curves)."""
    if curves.empty:
        return []
    seeds = sample_efficiency_seeds(policies, curves)
    if seeds.empty:
        return [
            "The learning curves record no validation capture (a store from before capture-based training, or "
            "agents trained without the eNMPC bound), so steps to 50 % / 80 % capture are not shown."
        ]
    from agents.sample_efficiency import ROLLING_EVALUATIONS

    levels = steps_levels(seeds)
    names = {f"steps_to_{lv}": f"steps to {lv} %" for lv in levels}
    names |= {f"steps_to_{lv}_censored": f"censored at {lv} %" for lv in levels}
    names |= {"budget": "budget [steps]", "best_capture_pct": "best capture [%]", "final_capture_pct":
              "final capture [%]"}
    return [
        styled(sample_efficiency_table(seeds), "Sample efficiency of the RL agents: IQM across seeds [95 % "
                "bootstrap CI] of the training steps to 50 % and 80 % validation capture", precision=1),
        CENSORING_NOTE.format(window=ROLLING_EVALUATIONS),
        styled(_whole_steps(seeds, levels).rename(columns=names), "Sample efficiency per seed (censored: level "
                "never reached, counted at the budget)", precision=1).hide(axis="index"),
    ]
