"""Capture on the run's days against the training budget: an agent trained for several budgets (the `curve`
profile's ``NAME_30k`` and ``NAME_100k`` aliases of ``NAME``) gives one row per budget, with the price-rank rule
(`rule_lmpc`) and SBM as the lines to reach.

A *family* is the controllers whose trainings differ only in their budget (every entry of the policy meta's config
but ``steps``, ``eval_every`` and ``seed`` equal); it is labelled by the name of its smallest budget. Per family
and budget: the capture IQM across days with its stratified bootstrap CI (the headline's statistics,
`benchmark.metrics.aggregate`) and the probability of beating the rule on a day (`reports.against_rule`); per
family the smallest budget at which the capture IQM reaches 50 % and the rule's IQM, "> B" (censored at the largest
budget B) when none does. A family with a single budget is not shown.
"""

from __future__ import annotations

import html
import json
import math

import pandas as pd

from benchmark.metrics import aggregate
from reports.against_rule import RULE_CONTROLLER, ci_text, rule_comparison
from reports.data import ReportData, policy_metas
from reports.display import Item, NamedFigure
from reports.fig_budgets import budget_figure
from reports.style import styled

SBM_CONTROLLER = "sbm"
CAPTURE_LEVEL_PCT = 50.0
_BUDGET_KEYS = ("steps", "eval_every", "seed")


def budget_families(metas: dict[tuple[str, int], dict]) -> pd.DataFrame:
    """One row per trained controller: its family (the name of the family's smallest budget) and its budget."""
    rows = []
    for (controller, _seed), meta in sorted(metas.items()):
        config = meta.get("config") or {}
        if "steps" not in config:
            continue
        key = json.dumps({k: v for k, v in config.items() if k not in _BUDGET_KEYS}, sort_keys=True, default=str)
        rows.append({"controller": controller, "key": key, "steps": int(config["steps"])})
    frame = pd.DataFrame(rows, columns=["controller", "key", "steps"]).drop_duplicates(["controller", "key"])
    if frame.empty:
        return pd.DataFrame(columns=["controller", "family", "steps"])
    smallest = frame.sort_values(["steps", "controller"]).groupby("key")["controller"].first()
    frame["family"] = frame["key"].map(smallest)
    return frame[["controller", "family", "steps"]].reset_index(drop=True)


def capture_stats(table: pd.DataFrame) -> pd.DataFrame:
    """Capture IQM and CI per controller: one `aggregate` of the run, shared by the budget rows and the lines."""
    return aggregate(table, kpis=("capture_pct",)).set_index("controller")


def reference_lines(capture: pd.DataFrame) -> dict[str, float]:
    """The capture IQM of the rule and of SBM, the lines a learner must reach (NaN where the run has none)."""
    return {name: float(capture.loc[name, "capture_pct_iqm"]) if name in capture.index else math.nan
            for name in (RULE_CONTROLLER, SBM_CONTROLLER)}


def budget_table(table: pd.DataFrame, metas: dict[tuple[str, int], dict],
                 capture: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per controller of a family with at least two budgets: family, steps, capture IQM and CI, P(beats rule);
    ``capture`` the run's `capture_stats` when already computed."""
    families = budget_families(metas)
    families = families[families.groupby("family")["steps"].transform("nunique") > 1]
    if families.empty:
        return pd.DataFrame()
    capture = capture_stats(table) if capture is None else capture
    against = rule_comparison(table, metas).set_index("controller")
    rows = []
    for row in families.itertuples():
        if row.controller not in capture.index:
            continue
        c = capture.loc[row.controller]
        beats = against.loc[row.controller] if row.controller in against.index else None
        rows.append({
            "family": row.family, "controller": row.controller, "steps": row.steps,
            "capture_iqm": c["capture_pct_iqm"], "capture_ci_low": c["capture_pct_ci_low"],
            "capture_ci_high": c["capture_pct_ci_high"],
            "p_beats_rule": math.nan if beats is None else beats["p_beats_rule"],
            "p_ci_low": math.nan if beats is None else beats["p_ci_low"],
            "p_ci_high": math.nan if beats is None else beats["p_ci_high"],
        })
    return pd.DataFrame(rows).sort_values(["family", "steps"], kind="stable").reset_index(drop=True)


def steps_to(budgets: pd.DataFrame, level: float) -> str:
    """The smallest budget of one family whose capture IQM reaches ``level``; "> B" (censored) when none does."""
    if math.isnan(level):
        return "–"
    reached = budgets[budgets["capture_iqm"] >= level]
    return f"{int(reached['steps'].min())}" if len(reached) else f"> {int(budgets['steps'].max())}"


def budget_display(budgets: pd.DataFrame, rule_capture: float) -> pd.DataFrame:
    """The table as the report and the README print it: one row per family and budget."""
    rows = []
    for family, group in budgets.groupby("family", sort=False):
        to_level, to_rule = steps_to(group, CAPTURE_LEVEL_PCT), steps_to(group, rule_capture)
        for r in group.itertuples():
            rows.append({
                "family": family, "controller": r.controller, "steps": r.steps,
                "capture IQM [95 % CI] (%)": ci_text(r.capture_iqm, r.capture_ci_low, r.capture_ci_high),
                "P(beats the rule on a day) [95 % CI] (%)": ci_text(r.p_beats_rule, r.p_ci_low, r.p_ci_high,
                                                                     scale=100.0, digits=0),
                "steps to 50 %": to_level, "steps to the rule": to_rule,
            })
    return pd.DataFrame(rows)


def budget_items(data: ReportData) -> list[Item]:
    """The learning-curve section's budget comparison (nothing when no agent was trained at two budgets)."""
    capture = capture_stats(data.table)
    budgets = budget_table(data.table, policy_metas(data.policies), capture)
    if budgets.empty:
        return []
    lines = reference_lines(capture)
    shown = budget_display(budgets, lines[RULE_CONTROLLER]).set_index(["family", "controller"])
    return [
        NamedFigure("capture_by_budget", budget_figure(budgets, lines)),
        styled(shown, "Capture on the run's days against the training budget: IQM across days [95 % CI], the "
               "probability of beating the rule on a day, and the smallest budget reaching 50 % capture and the "
               "rule's capture IQM (> B: not reached within the largest budget B)"),
    ]


def budget_markdown(table: pd.DataFrame, metas: dict[tuple[str, int], dict]) -> str:
    """The budget table as Markdown (the README's block of a `curve` run) from the run's KPI table and policy
    metas; "" without one."""
    capture = capture_stats(table)
    budgets = budget_table(table, metas, capture)
    if budgets.empty:
        return ""
    shown = budget_display(budgets, reference_lines(capture)[RULE_CONTROLLER])
    lines = ["| " + " | ".join(shown.columns) + " |", "|" + "---|" * len(shown.columns)]
    # A user's controller names: their HTML stays text; no pipe ends a cell.
    names = ("family", "controller")
    lines += ["| " + " | ".join((html.escape(str(v), quote=False) if column in names else str(v)).replace("|", "\\|")
                                for column, v in zip(shown.columns, row, strict=True)) + " |"
              for row in shown.itertuples(index=False)]
    return "\n".join(lines)
