"""The figures of one day, every controller's lowest seed on a shared time axis: price, net power and production
(`day_power_figure`) and the path-constrained outputs with their bounds (`day_constraints_figure`). Time of day
is in hours, powers in kW; per-step outputs are the plant's state at the end of each 15-minute interval (plotted
there), powers and prices are interval averages (plotted as steps over the interval)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, PathConstraint
from benchmark.units import CONTROL_INTERVAL_S, STEPS_PER_DAY
from reports.style import controller_palette, ordered_controllers


def day_trajectories(trajectories: pd.DataFrame, day: str) -> tuple[pd.DataFrame, dict[str, int]]:
    """The rows of one scenario, one cell per controller (its lowest seed), and which seed was taken."""
    rows = trajectories[trajectories["scenario"] == day]
    seeds = rows.groupby("controller")["seed"].min().to_dict()
    keep = rows[[seeds[c] == s for c, s in zip(rows["controller"], rows["seed"], strict=True)]]
    return keep.sort_values(["controller", "step"]), seeds


def _interval_hours(traj: pd.DataFrame) -> tuple[np.ndarray, float]:
    t = traj["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else CONTROL_INTERVAL_S
    return t / 3600.0, dt / 3600.0


def _step_xy(traj: pd.DataFrame, column: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An interval-average quantity as a step line over [t_k, t_k + dt]."""
    start, dt_h = _interval_hours(traj)
    values = traj[column].to_numpy(dtype=float) * scale
    if values.size == 0:
        return start, values
    return np.append(start, start[-1] + dt_h), np.append(values, values[-1])


def _end_xy(traj: pd.DataFrame, column: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A sampled output at the end of each interval."""
    start, dt_h = _interval_hours(traj)
    return start + dt_h, traj[column].to_numpy(dtype=float) * scale


def _line_style(order: int) -> dict[str, float]:
    """Earlier controllers drawn thicker and underneath, so identical trajectories stay visible."""
    return {"lw": max(1.1, 3.2 - 0.45 * order), "zorder": 2.0 + 0.1 * order, "alpha": 0.9}


def _mark_stop(
    ax: plt.Axes, traj: pd.DataFrame, column: str, colour: object, scale: float = 1.0, interval: bool = False
) -> None:
    """An X where an unfinished cell's trajectory ends (the controller or the plant failed there)."""
    if traj.empty or int(traj["step"].max()) >= STEPS_PER_DAY - 1:
        return
    x, y = (_step_xy if interval else _end_xy)(traj, column, scale)
    ax.plot([x[-1]], [y[-1]], marker="X", ms=9, color=colour, mec="black", ls="none", zorder=6)


def _hour_axis(ax: plt.Axes) -> None:
    ax.set_xlim(0, 24)
    ax.set_xticks(range(0, 25, 3))


def _controller_legend(
    fig: Figure,
    controllers: Sequence[str],
    palette: Mapping[str, object],
    labels: Mapping[str, str] | None = None,
    extra: Sequence[Line2D] = (),
) -> None:
    handles = [
        Line2D([], [], color=palette[c], label=(labels or {}).get(c, c), **{**_line_style(i), "lw": 2.0})
        for i, c in enumerate(controllers)
    ]
    if any("(stopped at step" in label for label in (labels or {}).values()):
        stop = Line2D(
            [], [], marker="X", ms=8, color="grey", mec="black", ls="none", label="cell failed here"
        )
        extra = [*extra, stop]
    fig.legend(handles=[*handles, *extra], loc="outside right upper", frameon=False, title="controller")


def _labels(day_rows: pd.DataFrame, seeds: Mapping[str, int], table: pd.DataFrame | None, day: str) -> dict:
    """Legend labels: the seed when a controller has several, and a failure mark for an unfinished day."""
    labels = {}
    multi = table is not None and table.groupby("controller")["seed"].nunique().gt(1)
    for controller, rows in day_rows.groupby("controller"):
        label = controller
        if table is not None and bool(multi.get(controller, False)):
            label += f" (seed {seeds[controller]})"
        if len(rows) and rows["step"].max() < STEPS_PER_DAY - 1:
            label += f" (stopped at step {int(rows['step'].max()) + 1})"
        labels[controller] = label
    return labels


def day_power_figure(
    trajectories: pd.DataFrame, day: str, currency: str = "currency", table: pd.DataFrame | None = None
) -> Figure | None:
    """Price, net power and production rate of every controller on one day (shared time axis)."""
    rows, seeds = day_trajectories(trajectories, day)
    if rows.empty:
        return None
    controllers = ordered_controllers(rows["controller"])
    palette = controller_palette(controllers)
    fig, (ax_p, ax_w, ax_n) = plt.subplots(
        3,
        1,
        figsize=(11, 8.2),
        sharex=True,
        layout="constrained",
        gridspec_kw={"height_ratios": [1, 1.4, 1.2]},
    )
    # The price is the same for every controller: draw it from the longest cell.
    longest = max((rows[rows["controller"] == c] for c in controllers), key=len)
    ax_p.plot(*_step_xy(longest, "price"), color="black", lw=1.4, drawstyle="steps-post")
    ax_p.axhline(0.0, color="grey", lw=0.8)
    ax_p.set_ylabel(f"price\n[{currency}/MWh]")
    ax_p.set_title(f"{day}: price, net power and production")
    for i, c in enumerate(controllers):
        traj = rows[rows["controller"] == c]
        style = _line_style(i)
        ax_w.plot(*_step_xy(traj, "p_net_w", 1e-3), color=palette[c], drawstyle="steps-post", **style)
        ax_n.plot(*_end_xy(traj, "product_mol_s"), color=palette[c], **style)
        _mark_stop(ax_w, traj, "p_net_w", palette[c], 1e-3, interval=True)
        _mark_stop(ax_n, traj, "product_mol_s", palette[c])
    ax_w.set_ylabel("net power\n[kW] (interval mean)")
    ax_n.set_ylabel("product rate\n[mol/s]")
    ax_n.set_xlabel("time of day [h]")
    for ax in (ax_p, ax_w, ax_n):
        _hour_axis(ax)
    _controller_legend(fig, controllers, palette, _labels(rows, seeds, table, day))
    return fig


def _panel_limits(values: np.ndarray, constraint: PathConstraint) -> tuple[float, float]:
    """Y range that shows the data and both bounds, with a margin."""
    finite = values[np.isfinite(values)]
    low = min(constraint.lower, finite.min()) if finite.size else constraint.lower
    high = max(constraint.upper, finite.max()) if finite.size else constraint.upper
    pad = 0.06 * (high - low or 1.0)
    return low - pad, high + pad


_SCALES = {"mol": (1e-6, "10⁶ mol")}  # the tank holds millions of mol: plotted in 10⁶ mol


_PANEL_ORDER = ("tank", "impurity", "dt_irc")  # the seed's Table 1 order; other constraints follow
_PANEL_TITLES = {
    "tank": "product tank holdup",
    "impurity": "product impurity",
    "dt_irc": "ΔT at the IRC",
    "sump": "sump holdup",
}
ZOOM_BELOW = 0.25  # add a zoomed tank panel when the tank moves over less than this share of its bound range


def day_constraints_figure(
    trajectories: pd.DataFrame,
    day: str,
    table: pd.DataFrame | None = None,
    constraints: Sequence[PathConstraint] = PATH_CONSTRAINTS,
    terminal_tank_mol: float = TERMINAL_TANK_MOL,
) -> Figure | None:
    """Every path-constrained output of every controller on one day, with the bounds as dashed lines.

    The tank's bounds are far apart compared with what a day of load shifting moves it, so when its
    trajectories span less than `ZOOM_BELOW` of the bound range a second, zoomed tank panel shows them around
    the terminal target.
    """
    rows, seeds = day_trajectories(trajectories, day)
    if rows.empty:
        return None
    controllers = ordered_controllers(rows["controller"])
    palette = controller_palette(controllers)
    ordered = sorted(constraints, key=lambda c: _PANEL_ORDER.index(c.name) if c.name in _PANEL_ORDER else 99)
    panels: list[tuple[PathConstraint, bool]] = []
    for c in ordered:
        panels.append((c, False))
        if c.output == "n_tank_mol":
            span = float(np.ptp(rows[c.output].to_numpy(dtype=float))) if len(rows) else 0.0
            if span < ZOOM_BELOW * (c.upper - c.lower):
                panels.append((c, True))
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(11, 2.1 * len(panels) + 1.0),
        sharex=True,
        layout="constrained",
        squeeze=False,
    )
    for ax, (c, zoom) in zip(axes[:, 0], panels, strict=True):
        is_tank = c.output == "n_tank_mol"
        scale, unit = _SCALES[c.unit] if is_tank else (1.0, c.unit)
        values = []
        for i, ctrl in enumerate(controllers):
            x, y = _end_xy(rows[rows["controller"] == ctrl], c.output, scale)
            ax.plot(x, y, color=palette[ctrl], **_line_style(i))
            _mark_stop(ax, rows[rows["controller"] == ctrl], c.output, palette[ctrl], scale)
            values.append(y)
        data = np.concatenate(values) if values else np.array([])
        if is_tank:
            ax.plot(
                [24.0],
                [terminal_tank_mol * scale],
                marker="D",
                color="firebrick",
                ms=7,
                ls="none",
                clip_on=False,
                zorder=5,
            )
        if zoom:
            ax.axhline(terminal_tank_mol * scale, color="firebrick", ls=":", lw=1.2)
            finite = np.append(data[np.isfinite(data)], terminal_tank_mol * scale)
            pad = 0.08 * (np.ptp(finite) or abs(finite.mean()) * 1e-3 or 1.0)
            ax.set_ylim(finite.min() - pad, finite.max() + pad)
            ax.set_ylabel(f"tank holdup, zoom\n[{unit}]")
            continue
        for bound in (c.lower, c.upper):
            ax.axhline(bound * scale, color="firebrick", ls="--", lw=1.2)
        bounds = PathConstraint(c.name, c.output, c.lower * scale, c.upper * scale, unit, c.source)
        ax.set_ylim(*_panel_limits(data, bounds))
        ax.set_ylabel(f"{_PANEL_TITLES.get(c.name, c.output)}\n[{unit}]")
    for ax in axes[:, 0]:
        _hour_axis(ax)
    axes[0, 0].set_title(f"{day}: constrained outputs (end of each 15-min interval)")
    axes[-1, 0].set_xlabel("time of day [h]")
    extra = [
        Line2D([], [], color="firebrick", ls="--", lw=1.2, label="path bounds"),
        Line2D([], [], color="firebrick", marker="D", ls=":", lw=1.2, label="terminal tank target"),
    ]
    _controller_legend(fig, controllers, palette, _labels(rows, seeds, table, day), extra)
    return fig
