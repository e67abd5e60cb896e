"""Every controller against the price-rank rule (`rule_lmpc`): the yardstick a learned scheduler must beat, and the
demonstrator of the agents trained with demonstrations (`agents.demonstrations`), on the same days.

Per controller, on the days where it and the rule both have a capture (days with an opportunity): the gain over
the rule in capture points (a seed's capture minus the rule's on that day; IQM across days of the per-day seed
means, stratified bootstrap CI as every other row, `benchmark.statistics.bootstrap_ci`) and the probability that
it beats the rule on a day (the mean across days of the share of its seeds above the rule, with the same
bootstrap's CI of that mean). The rule is deterministic, so a day's seeds differ only in the controller's.
"""

from __future__ import annotations

import html
import math

import numpy as np
import pandas as pd

from benchmark.experiment import BOUND_CONTROLLER, REFERENCE_CONTROLLER
from benchmark.metrics import bootstrap_ci, iqm
from reports.data import ReportData, experiment_role, policy_metas
from reports.display import Item
from reports.opportunity import ok_cells
from reports.style import fixed, ordered_controllers, styled

RULE_CONTROLLER = "rule_lmpc"
COMPARISON_COLUMNS = ("controller", "days", "demonstrations", "gain_iqm", "gain_ci_low", "gain_ci_high",
                      "p_beats_rule", "p_ci_low", "p_ci_high")


def demonstrations_label(metas: dict[tuple[str, int], dict], controller: str) -> str:
    """What a controller was shown in training: "rule, N days", "none" for a trained one without, "" untrained."""
    configs = [meta.get("config", {}) for (name, _), meta in metas.items() if name == controller]
    if not configs:
        return ""
    days = {int((config.get("demonstrations") or {}).get("days", 0)) for config in configs}
    return ", ".join(f"rule, {d} days" if d else "none" for d in sorted(days))


def rule_comparison(table: pd.DataFrame, metas: dict[tuple[str, int], dict] | None = None,
                    excluded: tuple[str, ...] = (REFERENCE_CONTROLLER, BOUND_CONTROLLER)) -> pd.DataFrame:
    """One row per controller (the rule and ``excluded`` left out): days compared, demonstrations, gain over the
    rule [capture points] IQM and CI, probability of beating the rule on a day and CI (module docstring)."""
    ok = ok_cells(table)
    ok = ok[np.isfinite(ok["capture_pct"].astype(float))]
    rule = ok[ok["controller"] == RULE_CONTROLLER].groupby("scenario")["capture_pct"].mean()
    rows = []
    for controller in ordered_controllers(ok["controller"].unique()):
        if controller == RULE_CONTROLLER or controller in excluded:
            continue
        cells = ok[(ok["controller"] == controller) & ok["scenario"].isin(rule.index)]
        if cells.empty:
            continue
        gains = {day: (group["capture_pct"].astype(float) - rule[day]).to_numpy()
                 for day, group in cells.groupby("scenario")}
        beats = {day: (gain > 0).astype(float) for day, gain in gains.items()}
        gain_low, gain_high = bootstrap_ci(gains)
        beat_low, beat_high = bootstrap_ci(beats, statistic=np.mean)
        rows.append({
            "controller": controller,
            "days": len(gains),
            "demonstrations": demonstrations_label(metas or {}, controller),
            "gain_iqm": iqm([g.mean() for g in gains.values()]),
            "gain_ci_low": gain_low, "gain_ci_high": gain_high,
            "p_beats_rule": float(np.mean([b.mean() for b in beats.values()])),
            "p_ci_low": beat_low, "p_ci_high": beat_high,
        })
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)


def ci_text(value: float, low: float, high: float, scale: float = 1.0, digits: int = 1) -> str:
    """"value [low, high]" scaled, "value" without an interval, "–" without a value."""
    if math.isnan(value):
        return "–"
    text = fixed(value * scale, digits)
    return text if math.isnan(low) else f"{text} [{fixed(low * scale, digits)}, {fixed(high * scale, digits)}]"


def rule_comparison_display(comparison: pd.DataFrame) -> pd.DataFrame:
    """The comparison as the report prints it (intervals as text, the probability in %)."""
    return pd.DataFrame({
        "controller": comparison["controller"],
        "days": comparison["days"],
        "demonstrations": comparison["demonstrations"].replace("", "–"),
        "gain over the rule, IQM [95 % CI] (capture points)": [
            ci_text(r.gain_iqm, r.gain_ci_low, r.gain_ci_high) for r in comparison.itertuples()],
        "P(beats the rule on a day) [95 % CI] (%)": [
            ci_text(r.p_beats_rule, r.p_ci_low, r.p_ci_high, scale=100.0, digits=0)
            for r in comparison.itertuples()],
    }).set_index("controller")


def against_rule_markdown(comparison: pd.DataFrame) -> str:
    """The comparison as a Markdown table (the README's headline block); "" when there is nothing to compare."""
    if comparison.empty:
        return ""
    shown = rule_comparison_display(comparison)
    lines = ["| controller | " + " | ".join(shown.columns) + " |", "|" + "---|" * (len(shown.columns) + 1)]
    # A user's controller name: its HTML stays text, its pipes do not end the cell.
    lines += ["| " + " | ".join(str(v).replace("|", "\\|") for v in (html.escape(name, quote=False), *row)) + " |"
              for name, row in zip(shown.index, shown.itertuples(index=False), strict=True)]
    return "\n".join(lines)


def against_rule_items(data: ReportData) -> list[Item]:
    """The capture section's comparison with the rule (nothing when the run has no rule cells)."""
    exp = data.manifest.get("experiment", {}) if isinstance(data.manifest.get("experiment"), dict) else {}
    excluded = tuple(name for name in (experiment_role(exp, "reference", REFERENCE_CONTROLLER),
                                       experiment_role(exp, "bound", BOUND_CONTROLLER)) if name)
    comparison = rule_comparison(data.table, policy_metas(data.policies), excluded)
    if comparison.empty:
        return []
    return [styled(
        rule_comparison_display(comparison),
        f"Against the price-rank rule ({RULE_CONTROLLER}), the demonstrator of agents trained with demonstrations, "
        "on the days both have a capture: gain in capture points (IQM across days of the per-day seed means) and "
        "the probability of beating the rule on a day (mean across days of the share of seeds above it); "
        "stratified bootstrap 95 % CIs with at least 10 days",
    )]
