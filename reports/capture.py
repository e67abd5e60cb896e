"""The report's lead: how much of the perfect-information saving each controller captures, and where.

Capture (``capture_pct`` of the KPI table) places a controller's day between two references: the economic
steady state (the cheapest constant operation meeting demand) at 0 % and the eNMPC with perfect price
information, the bound, at 100 %. It is defined only on days with an *opportunity*, where the bound saves a
meaningful amount against the reference (``benchmark.metrics.derive_relative_kpis``); on the other days no method
can gain much, which is a property of the day, not of a controller, so they are shown as such and left out of the
capture statistics.

The builders here are pure (frames in, frames or figures out), like those of `reports.figures`; the README's
headline (`reports.readme`) uses the same per-controller numbers (`controller_summary`) as the report.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.metrics import MIN_DAYS_FOR_CI, aggregate, iqm
from benchmark.scenario_selection import DAY_TYPES
from benchmark.scenarios import day_type_of, get_market
from reports.figures import (
    REFERENCE_CONTROLLER,
    Item,
    NamedFigure,
    ReportData,
    _styled,
    controller_palette,
    experiment_role,
    ordered_controllers,
)

# The strip's x range [%]: the reference (0) and the bound (100) with room on both sides. A day's capture can be
# far outside (a small opportunity turns a modest loss into −500 %): such markers sit on the edge, value printed.
CAPTURE_RANGE = (-50.0, 150.0)
SUMMARY_KPIS = ("capture_pct", "savings_pct", "savings_vs_nominal_pct")
NO_DAY_TYPE = "no day type"  # a scenario without a bundled day type (a user price file, a non-test day)
NO_OPPORTUNITY_COLOUR = "0.88"

# Per-day status in the strip, in display order of the rows that have no capture.
OPPORTUNITY, NO_OPPORTUNITY, NO_BOUND, NO_RESULT = "opportunity", "no opportunity", "no bound", "no finished cell"


# --------------------------------------------------------------------------------------------- days


def market_of(scenario: str) -> str:
    """The market of a scenario name (``epex_da/2024-07-07`` -> ``epex_da``); the name itself without a slash."""
    return scenario.split("/", 1)[0]


def date_of(scenario: str) -> str:
    return scenario.rsplit("/", 1)[-1]


def market_currency(market: str) -> str:
    try:
        return get_market(market).currency
    except ValueError:
        return "currency"


def _ok(table: pd.DataFrame) -> pd.DataFrame:
    return table[table["status"] == "ok"]


def day_opportunities(table: pd.DataFrame) -> pd.DataFrame:
    """One row per scenario of the run: market, day type, currency, the opportunity and the day's status.

    ``opportunity`` = reference − bound adjusted cost [the market's currency per day], the mean over the day's
    seeds (with noisy forecasts each seed has its own bound). ``status``: "opportunity" (capture defined),
    "no opportunity" (the bound saves too little on some seed of the day, as `benchmark.metrics.aggregate`
    counts it), "no bound" (no bound cell finished on the day) or "no finished cell" (no ok cell to judge by).
    Sorted by opportunity, largest first; days without a known opportunity last.
    """
    rows = []
    for scenario, cells in table.groupby("scenario", sort=True):
        per_seed = (cells["reference_cost"].astype(float) - cells["bound_cost"].astype(float)).groupby(
            cells["seed"]
        ).mean()
        opportunity = float(per_seed.mean()) if per_seed.notna().any() else math.nan
        flags = _ok(cells)["no_opportunity"].dropna().astype(bool)
        if not math.isfinite(opportunity):
            status = NO_BOUND
        elif flags.empty:
            status = NO_RESULT
        else:
            status = NO_OPPORTUNITY if flags.any() else OPPORTUNITY
        market = market_of(str(scenario))
        rows.append(
            {
                "scenario": scenario,
                "market": market,
                "day_type": day_type_of(str(scenario)) or NO_DAY_TYPE,
                "currency": market_currency(market),
                "opportunity": opportunity,
                "status": status,
            }
        )
    frame = pd.DataFrame(rows, columns=["scenario", "market", "day_type", "currency", "opportunity", "status"])
    frame["_known"] = frame["opportunity"].notna()
    frame = frame.sort_values(["_known", "opportunity", "scenario"], ascending=[False, False, True], kind="stable")
    return frame.drop(columns="_known").set_index("scenario")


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
    ok = _ok(table)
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


def _fixed(value: float, digits: int) -> str:
    """``value`` with ``digits`` decimals; a value that rounds to zero prints as 0, without a noise sign."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def interval_text(row: pd.Series | dict, kpi: str, digits: int = 1) -> str:
    """``IQM [low, high]``; ``IQM (n < 10)`` when too few days for a CI; ``–`` when the KPI has no value."""
    value = row.get(f"{kpi}_iqm", math.nan)
    if value is None or not math.isfinite(float(value)):
        return "–"
    low, high = row.get(f"{kpi}_ci_low", math.nan), row.get(f"{kpi}_ci_high", math.nan)
    if math.isfinite(float(low)) and math.isfinite(float(high)):
        return f"{_fixed(value, digits)} [{_fixed(low, digits)}, {_fixed(high, digits)}]"
    note = row.get(f"{kpi}_ci_note") or f"n < {MIN_DAYS_FOR_CI}"
    return f"{_fixed(value, digits)} ({note})"


def number_text(value: object, digits: int = 2) -> str:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "–"
    return _fixed(v, digits) if math.isfinite(v) else "–"


CAPTURE_COLUMNS = (
    "capture IQM [95 % CI] (%)",
    "pooled savings vs economic steady state (%)",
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
    ok = _ok(table)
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


# --------------------------------------------------------------------------------------------- per day strip


def strip_data(table: pd.DataFrame) -> pd.DataFrame:
    """Per day and controller: the seed mean, min and max of capture_pct and the number of seeds with a value."""
    ok = _ok(table)
    rows = []
    for (scenario, controller), cells in ok.groupby(["scenario", "controller"]):
        v = cells["capture_pct"].to_numpy(dtype=float)
        v = v[np.isfinite(v)]
        if v.size:
            rows.append(
                {
                    "scenario": scenario,
                    "controller": controller,
                    "mean": float(v.mean()),
                    "low": float(v.min()),
                    "high": float(v.max()),
                    "seeds": int(v.size),
                }
            )
    return pd.DataFrame(rows, columns=["scenario", "controller", "mean", "low", "high", "seeds"])


def _day_label(scenario: str, day: pd.Series) -> str:
    kind = "" if day["day_type"] == NO_DAY_TYPE else f", {day['day_type']}"
    return f"{date_of(scenario)} ({day['market']}{kind})"


def _row_note(day: pd.Series) -> str:
    if day["status"] == NO_OPPORTUNITY:
        return f"no opportunity ({day['opportunity']:.2f} {day['currency']})"
    if day["status"] == NO_BOUND:
        return "no bound on this day: capture undefined"
    if day["status"] == NO_RESULT:
        return "no finished cell on this day"
    return ""


def capture_strip_figure(table: pd.DataFrame, x_range: tuple[float, float] = CAPTURE_RANGE) -> Figure | None:
    """One row per day (largest opportunity on top): capture [%] of every controller, and the day's opportunity.

    Left: a marker per controller at its seed-mean capture, with a line over the seed range when it has several
    seeds; values outside ``x_range`` are drawn on its edge as a triangle pointing outwards, with the value
    printed. Rows of days where capture is undefined (no opportunity, no bound) are a labelled grey band.
    Right: the opportunity (reference − bound) of each day in its market's currency.
    """
    days = day_opportunities(table)
    if days.empty:
        return None
    strip = strip_data(table)
    controllers = ordered_controllers(_ok(table)["controller"]) or ordered_controllers(table["controller"])
    palette = controller_palette(controllers)
    n = len(days)
    fig, (ax, ax_o) = plt.subplots(
        1,
        2,
        figsize=(12.5, 0.52 * n + 2.0),
        sharey=True,
        layout="constrained",
        gridspec_kw={"width_ratios": [3.2, 1]},
    )
    low, high = x_range
    pad = 0.04 * (high - low)
    offsets = np.linspace(-0.28, 0.28, len(controllers)) if len(controllers) > 1 else np.zeros(1)
    beyond = False
    for i, (scenario, day) in enumerate(days.iterrows()):
        if day["status"] != OPPORTUNITY:
            for axis in (ax, ax_o):
                axis.axhspan(i - 0.5, i + 0.5, color=NO_OPPORTUNITY_COLOUR, zorder=0, lw=0)
            ax.text((low + high) / 2, i, _row_note(day), ha="center", va="center", fontsize=9, color="0.3",
                    zorder=1)
        rows = strip[strip["scenario"] == scenario].set_index("controller")
        for offset, controller in zip(offsets, controllers, strict=True):
            if controller not in rows.index:
                continue
            r = rows.loc[controller]
            y = i + offset
            colour = palette[controller]
            if r["seeds"] > 1:
                ax.plot(np.clip([r["low"], r["high"]], low, high), [y, y], color=colour, lw=1.6, alpha=0.7,
                        zorder=3)
            x = float(r["mean"])
            if low <= x <= high:
                ax.plot([x], [y], "o", color=colour, mec="black", mew=0.5, ms=7, zorder=4)
                continue
            beyond = True
            edge, marker, align = (high, ">", "right") if x > high else (low, "<", "left")
            ax.plot([edge], [y], marker, color=colour, mec="black", mew=0.5, ms=8, zorder=4, clip_on=False)
            shift = -0.02 * (high - low) if x > high else 0.02 * (high - low)
            ax.text(edge + shift, y, f"{x:.0f}", ha=align, va="center", fontsize=7.5, color=colour, zorder=4)
        if math.isfinite(day["opportunity"]):
            colour = "tab:green" if day["status"] == OPPORTUNITY else "0.55"
            ax_o.barh(i, day["opportunity"], color=colour, alpha=0.75, height=0.6)
            ax_o.text(day["opportunity"], i, f" {day['opportunity']:.1f} {day['currency']}", va="center",
                      ha="left" if day["opportunity"] >= 0 else "right", fontsize=8)
    for x, ls in ((0.0, "-"), (100.0, "--")):
        ax.axvline(x, color="black", ls=ls, lw=1.0, zorder=2)
    ax.set_xlim(low - pad, high + pad)
    ax.set_ylim(n - 0.5, -0.5)
    ax.set_yticks(range(n), [_day_label(s, d) for s, d in days.iterrows()])
    ax.set_xlabel(
        "capture of the bound's saving [%]\n(0 = reference: economic steady state, 100 = bound)"
    )
    ax.set_title("capture per day, largest opportunity on top")
    ax.grid(axis="y", visible=False)
    for axis in (ax, ax_o):  # faint separators: each row is one day
        for edge_y in np.arange(0.5, n - 0.5):
            axis.axhline(edge_y, color="0.8", lw=0.6, zorder=0.5)
    ax_o.axvline(0.0, color="black", lw=0.8)
    currencies = sorted(set(days["currency"]))
    unit = currencies[0] if len(currencies) == 1 else "market currency"
    ax_o.set_xlabel(f"opportunity\n(reference − bound) [{unit}/day]")
    ax_o.set_title("what there is to gain")
    ax_o.grid(axis="y", visible=False)
    finite = days["opportunity"].dropna()
    if len(finite):
        lo, hi = min(0.0, float(finite.min())), max(0.0, float(finite.max()))
        ax_o.set_xlim(lo - 0.45 * (hi - lo or 1.0) * (lo < 0), hi + 0.45 * (hi - lo or 1.0))
    handles: list[object] = [
        Line2D([], [], marker="o", color=palette[c], mec="black", mew=0.5, ls="none", ms=7, label=c)
        for c in controllers
    ]
    if (strip["seeds"] > 1).any():
        handles.append(Line2D([], [], color="grey", lw=1.6, label="seed range"))
    if beyond:
        handles.append(Line2D([], [], marker=">", color="grey", mec="black", ls="none", ms=8,
                              label=f"beyond {low:.0f}…{high:.0f} % (value printed)"))
    handles += [
        Line2D([], [], color="black", lw=1.0, label="reference (0 %)"),
        Line2D([], [], color="black", ls="--", lw=1.0, label="bound (100 %)"),
    ]
    if (days["status"] != OPPORTUNITY).any():
        handles.append(Patch(color=NO_OPPORTUNITY_COLOUR, label="capture undefined"))
    fig.legend(handles=handles, loc="outside right upper", frameon=False, title="controller")
    return fig


# --------------------------------------------------------------------------------------------- section


def roles_sentence(manifest: dict, table: pd.DataFrame | None = None) -> str:
    """One line naming the reference and the bound of a run (from its manifest, and whether the bound ran)."""
    exp = manifest.get("experiment", {}) if isinstance(manifest.get("experiment"), dict) else {}
    reference = experiment_role(exp, "reference", "steady_state") or "steady_state"
    bound = experiment_role(exp, "bound", REFERENCE_CONTROLLER)
    has_bound = table is None or ("bound_cost" in table and table["bound_cost"].notna().any())
    text = (
        f"Reference (0 %): `{reference}` at the economic steady state, the cheapest constant operation that "
        "meets demand; "
    )
    if bound is None or not has_bound:
        return text + "no perfect-information bound in this run, so capture is undefined."
    return text + f"bound (100 %): `{bound}` with perfect price information."


def capture_section(data: ReportData) -> list[Item]:
    """The report's first section: capture per controller, per market and day type, and per day."""
    table = data.table
    if not len(table) or _ok(table).empty:
        return ["No finished (ok) cells in this run, so there is no capture to show."]
    items: list[Item] = [roles_sentence(data.manifest, table)]
    items.append(
        _styled(
            capture_table(table, data.trajectories),
            "Per controller: capture IQM across days [95 % CI], or (n < 10) when fewer than 10 days have a "
            "capture; savings IQM across days; days with opportunity of the controller's days; time in violation "
            "(any constraint), mean per day; largest terminal deviations",
        )
    )
    groups = group_capture(table)
    if not groups.empty:
        items.append(
            _styled(
                groups,
                "Capture IQM [%] per market and per day type; (k/n d): k days with opportunity of the group's "
                "n days; – where the controller has no capture in the group",
                precision=1,
            )
        )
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
