"""The per-day capture strip: every controller's capture of the bound's saving on each day of the run, largest
opportunity on top, next to the day's opportunity."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from reports.opportunity import (
    NO_BOUND,
    NO_DAY_TYPE,
    NO_OPPORTUNITY,
    NO_RESULT,
    OPPORTUNITY,
    date_of,
    day_opportunities,
    ok_cells,
)
from reports.style import controller_palette, ordered_controllers

# The strip's x range [%]: the reference (0) and the bound (100) with room on both sides. A day's capture can be
# far outside (a small opportunity turns a modest loss into −500 %): such markers sit on the edge, value printed.
CAPTURE_RANGE = (-50.0, 150.0)
NO_OPPORTUNITY_COLOUR = "0.88"


def strip_data(table: pd.DataFrame) -> pd.DataFrame:
    """Per day and controller: the seed mean, min and max of capture_pct and the number of seeds with a value."""
    ok = ok_cells(table)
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
    controllers = ordered_controllers(ok_cells(table)["controller"]) or ordered_controllers(table["controller"])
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
        "capture of the bound's saving [%]\n(0 = reference: economic steady state,\n100 = bound)"
    )
    ax.set_title("capture per day, largest opportunity on top")
    ax.grid(axis="y", visible=False)
    for axis in (ax, ax_o):  # faint separators: each row is one day
        for edge_y in np.arange(0.5, n - 0.5):
            axis.axhline(edge_y, color="0.8", lw=0.6, zorder=0.5)
    ax_o.axvline(0.0, color="black", lw=0.8)
    currencies = sorted(set(days["currency"]))
    unit = currencies[0] if len(currencies) == 1 else "market currency"
    ax_o.set_xlabel(f"opportunity\n(reference − bound)\n[{unit}/day]")  # three short lines: the panel is narrow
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
