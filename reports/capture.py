"""The report's lead: how much of the perfect-information saving each controller captures, per controller
(`controller_summary`, `capture_table`), per market and day type (`group_capture`), and the capture section that
shows them with the per-day strip (`reports.fig_capture`). Capture (``capture_pct`` of the KPI table) places a
controller's day between the economic steady state (the cheapest constant operation meeting demand) at 0 % and
the eNMPC with perfect price information, the bound, at 100 %, on days with an opportunity only
(`reports.opportunity`). The README's headline (`reports.readme`) uses the same per-controller numbers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.experiment import BOUND_CONTROLLER, REFERENCE_CONTROLLER
from benchmark.metrics import MIN_DAYS_FOR_CI, aggregate, iqm
from benchmark.scenario_selection import DAY_TYPES
from reports.against_rule import against_rule_items
from reports.data import ReportData, experiment_role
from reports.display import Item, NamedFigure, md_code
from reports.fig_capture import capture_strip_figure
from reports.opportunity import NO_DAY_TYPE, OPPORTUNITY, day_opportunities, ok_cells
from reports.style import fixed, ordered_controllers, styled

SUMMARY_KPIS = ("capture_pct", "savings_pct", "savings_vs_nominal_pct")


# --------------------------------------------------------------------------------------------- per controller


def _violation_hours_per_day(cells: pd.DataFrame) -> float:
    """Time in violation of any path constraint [h/day]: the sum over constraints, per-day seed means averaged."""
    total = sum(cells[f"viol_{c.name}_time_s"].astype(float) for c in PATH_CONSTRAINTS)
    per_day = total.groupby(cells["scenario"]).mean()
    return float(per_day.mean()) / 3600.0 if len(per_day) else math.nan


def _abs_max(values: pd.Series) -> float:
    v = values.astype(float).abs()
    return float(v.max()) if v.notna().any() else math.nan


def controller_summary(table: pd.DataFrame, trajectories: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per controller (plot order) the numbers the capture table and the README headline show.

    From `benchmark.metrics.aggregate` (per-day seed means, IQM across days, stratified bootstrap CI with at least
    ten days): ``days``, ``cells``, ``failed_cells``, ``days_with_opportunity``, ``no_opportunity_days``,
    ``pooled_savings_pct`` and ``<kpi>_iqm/_ci_low/_ci_high/_n_days/_ci_note`` of SUMMARY_KPIS. Besides:
    ``violation_h_per_day`` (any path constraint), ``max_abs_terminal_dev_pct`` (tank),
    ``max_abs_sump_dev_mol``, ``solver_failures`` (steps, summed over cells) and ``median_solve_ms``: the median
    decision time over the decisions that solved something (look-ups of a stored plan excluded), from
    ``trajectories`` when given (with a ``solved`` column), else the median of the cells' own medians.
    Controllers without an ok cell are left out.
    """
    ok = ok_cells(table)
    if ok.empty:
        return pd.DataFrame()
    stats = aggregate(table, kpis=SUMMARY_KPIS).set_index("controller")
    rows = []
    for controller in ordered_controllers(stats.index):
        cells = ok[ok["controller"] == controller]
        row = stats.loc[controller].to_dict()
        row.update(
            {
                "controller": controller,
                "violation_h_per_day": _violation_hours_per_day(cells),
                "max_abs_terminal_dev_pct": _abs_max(cells["terminal_dev_pct"]),
                "max_abs_sump_dev_mol": _abs_max(cells["terminal_sump_dev_mol"]),
                "solver_failures": int(cells["solver_failures"].fillna(0).sum()),
                "median_solve_ms": _median_solve_ms(cells, controller, trajectories),
            }
        )
        rows.append(row)
    return pd.DataFrame(rows).set_index("controller")


def _median_solve_ms(cells: pd.DataFrame, controller: str, trajectories: pd.DataFrame | None) -> float:
    if trajectories is not None and "solved" in trajectories and len(trajectories):
        rows = trajectories[trajectories["controller"] == controller]
        keys = set(zip(cells["scenario"], cells["seed"], strict=True))
        mask = np.array([k in keys for k in zip(rows["scenario"], rows["seed"], strict=True)], dtype=bool)
        rows = rows[mask]  # a boolean array even when empty (an empty list would select columns)
        solved = np.array([True if pd.isna(v) else bool(v) for v in rows["solved"]], dtype=bool)
        t = rows["solve_time_s"].to_numpy(dtype=float)[solved]
        t = t[np.isfinite(t)]
        if t.size:
            return 1e3 * float(np.median(t))
    p50 = cells["solve_p50_s"].astype(float).dropna()
    return 1e3 * float(p50.median()) if len(p50) else math.nan


def interval_text(row: pd.Series | dict, kpi: str, digits: int = 1) -> str:
    """``IQM [low, high]``; ``IQM (n < 10)`` when too few days for a CI; ``–`` when the KPI has no value."""
    value = row.get(f"{kpi}_iqm", math.nan)
    if value is None or not math.isfinite(float(value)):
        return "–"
    low, high = row.get(f"{kpi}_ci_low", math.nan), row.get(f"{kpi}_ci_high", math.nan)
    if math.isfinite(float(low)) and math.isfinite(float(high)):
        return f"{fixed(value, digits)} [{fixed(low, digits)}, {fixed(high, digits)}]"
    note = row.get(f"{kpi}_ci_note") or f"n < {MIN_DAYS_FOR_CI}"
    return f"{fixed(value, digits)} ({note})"


def number_text(value: object, digits: int = 2) -> str:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "–"
    return fixed(v, digits) if math.isfinite(v) else "–"


CAPTURE_COLUMNS = (
    "capture IQM [95 % CI] (%)",
    "pooled savings vs economic steady state (%)",
    "of it electricity (%)",
    "of it inventory (%)",
    "savings vs economic steady state, IQM (%)",
    "savings vs nominal, IQM (%)",
    "days with opportunity / days",
    "time in violation (h/day)",
    "max |terminal tank dev| (%)",
    "max |terminal sump dev| (mol)",
)


def capture_table(table: pd.DataFrame, trajectories: pd.DataFrame | None = None) -> pd.DataFrame:
    """The report's lead table: one row per controller, the columns of CAPTURE_COLUMNS as text."""
    summary = controller_summary(table, trajectories)
    if summary.empty:
        return pd.DataFrame(columns=list(CAPTURE_COLUMNS))
    rows = {}
    for controller, s in summary.iterrows():
        rows[controller] = dict(
            zip(
                CAPTURE_COLUMNS,
                (
                    interval_text(s, "capture_pct", 1),
                    number_text(s["pooled_savings_pct"], 2),
                    number_text(s["pooled_electricity_pct"], 2),
                    number_text(s["pooled_inventory_pct"], 2),
                    interval_text(s, "savings_pct", 2),
                    interval_text(s, "savings_vs_nominal_pct", 2),
                    f"{int(s['days_with_opportunity'])} / {int(s['days'])}",
                    number_text(s["violation_h_per_day"], 2),
                    number_text(s["max_abs_terminal_dev_pct"], 3),
                    number_text(s["max_abs_sump_dev_mol"], 1),
                ),
                strict=True,
            )
        )
    frame = pd.DataFrame.from_dict(rows, orient="index")
    frame.index.name = "controller"
    return frame


# --------------------------------------------------------------------------------------------- per group


def _group_label(name: str, days: pd.DataFrame) -> str:
    with_opp = int((days["status"] == OPPORTUNITY).sum())
    return f"{name} ({with_opp}/{len(days)} d)"


def group_capture(table: pd.DataFrame) -> pd.DataFrame:
    """Capture IQM per controller (rows) and group of days (columns): per market, then per day type.

    Columns are a two-level index (``market`` / ``day type``, then ``<name> (k/n d)``: k days with opportunity of
    the group's n days). A value is the IQM across the group's days of the per-day seed means of capture_pct;
    NaN where the controller has no capture in the group.
    """
    ok = ok_cells(table)
    days = day_opportunities(table)
    if ok.empty or days.empty:
        return pd.DataFrame()
    groups: list[tuple[str, str, list[str]]] = []
    for market in sorted(days["market"].unique()):
        in_group = days[days["market"] == market]
        groups.append(("market", _group_label(market, in_group), list(in_group.index)))
    for day_type in (*DAY_TYPES, NO_DAY_TYPE):
        in_group = days[days["day_type"] == day_type]
        if len(in_group):
            groups.append(("day type", _group_label(day_type, in_group), list(in_group.index)))
    controllers = ordered_controllers(ok["controller"])
    per_day = ok.groupby(["controller", "scenario"])["capture_pct"].mean()
    data = {}
    for kind, label, scenarios in groups:
        column = []
        for controller in controllers:
            values = per_day.get(controller, pd.Series(dtype=float))
            column.append(iqm(values.reindex(scenarios).to_numpy(dtype=float)))
        data[(kind, label)] = column
    frame = pd.DataFrame(data, index=pd.Index(controllers, name="controller"))
    frame.columns = pd.MultiIndex.from_tuples(frame.columns, names=["group", "days"])
    return frame


# --------------------------------------------------------------------------------------------- section


def roles_sentence(manifest: dict, table: pd.DataFrame | None = None) -> str:
    """One line naming the reference and the bound of a run (from its manifest, and whether the bound ran)."""
    exp = manifest.get("experiment", {}) if isinstance(manifest.get("experiment"), dict) else {}
    reference = experiment_role(exp, "reference", REFERENCE_CONTROLLER) or REFERENCE_CONTROLLER
    bound = experiment_role(exp, "bound", BOUND_CONTROLLER)
    has_bound = table is None or ("bound_cost" in table and table["bound_cost"].notna().any())
    text = (
        f"Reference (0 %): {md_code(reference)} at the economic steady state, the cheapest constant operation that "
        "meets demand; "
    )
    if bound is None or not has_bound:
        return text + "no perfect-information bound in this run, so capture is undefined."
    return text + f"bound (100 %): {md_code(bound)} with perfect price information."


def capture_section(data: ReportData) -> list[Item]:
    """The report's first section: capture per controller, per market and day type, and per day."""
    table = data.table
    if not len(table) or ok_cells(table).empty:
        return ["No finished (ok) cells in this run, so there is no capture to show."]
    items: list[Item] = [roles_sentence(data.manifest, table)]
    items.append(
        styled(
            capture_table(table, data.trajectories),
            "Per controller: capture IQM across days [95 % CI], or (n < 10) when fewer than 10 days have a "
            "capture; savings IQM across days; days with opportunity of the controller's days; time in violation "
            "(any constraint), mean per day; largest terminal deviations",
        )
    )
    groups = group_capture(table)
    if not groups.empty:
        items.append(
            styled(
                groups,
                "Capture IQM [%] per market and per day type; (k/n d): k days with opportunity of the group's "
                "n days; – where the controller has no capture in the group",
                precision=1,
            )
        )
    items.extend(against_rule_items(data))
    if not table["bound_cost"].notna().any():
        items.append("This run has no bound cells, so there is no per-day capture to show.")
        return items
    fig = capture_strip_figure(table)
    if fig is not None:
        items.append(NamedFigure("capture_strip", fig))
        days = day_opportunities(table)
        n_without = int((days["status"] != OPPORTUNITY).sum())
        items.append(
            f"{len(days)} days, {len(days) - n_without} with opportunity. Grey rows are days on which capture is "
            "undefined: the bound saves less than max(1 currency unit, 0.5 % of the reference's energy at the "
            "day's mean |price|), so no method can gain much there. Capture above 100 % means a controller beat "
            "the bound (the day is flagged suspicious, see the KPI section)."
        )
    return items
