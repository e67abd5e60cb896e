"""Figures and tables of a run's report, read from the result store.

The builders are pure: they take the frames the store returns and give back a matplotlib `Figure`, a
`DataFrame` or ``None`` when their data does not exist. The ``*_section`` functions combine them into the
items one notebook cell shows (markdown text, tables, named figures), and `show` displays those items, saving
each figure as ``fig_<name>.png`` in the report directory. The notebooks only call these functions, so
everything a report shows can be tested without a kernel.

Conventions: time of day in hours; powers in kW; prices in the market's currency per MWh; per-step outputs are
the plant's state at the END of each 15-minute interval (plotted there), powers and prices are interval
averages (plotted as steps over the interval).
"""

from __future__ import annotations

import io
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures are rendered to PNG, never shown in a window

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, PathConstraint
from benchmark.controller import trained_controller_names
from benchmark.episode import STEPS_PER_DAY
from benchmark.metrics import BOUND_TOLERANCE, aggregate, iqm_interval
from benchmark.store import Store
from benchmark.tables import kpi_table

REFERENCE_CONTROLLER = "enmpc"
# Columns a learning curve may carry with the eNMPC return on the same validation days (written by training).
REFERENCE_RETURN_COLUMNS = ("enmpc_return", "reference_return")
# Plot order: the baselines from simplest to the perfect-information bound, then the RL agents, then the rest.
CONTROLLER_ORDER = ("steady_state", "lmpc", "sbm", "enmpc", "direct_rl", "rl_lmpc")
FIGURE_DPI = 110  # sharp enough for a README, small enough to keep the HTML light (≈100 kB a figure)
MIN_TIME_S = 1e-7  # floor for log-scale time plots: a trivial controller's act() can measure as 0
CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000

sns.set_theme(style="whitegrid", context="notebook")


# --------------------------------------------------------------------------------------------- data


@dataclass(frozen=True)
class ReportData:
    """Everything a report reads from the store, loaded once."""

    store_path: str
    run_id: str
    manifest: dict
    table: pd.DataFrame  # kpi_table: one row per cell
    trajectories: pd.DataFrame  # one row per step of every cell of the run
    curves: pd.DataFrame  # learning curves
    policies: pd.DataFrame  # trained policies (meta as a JSON string)
    out_dir: str | None = None  # where `show` saves the figures' PNGs


def load_run(store_path: str | Path, run_id: str, out_dir: str | Path | None = None) -> ReportData:
    path = Path(store_path)
    if not path.exists():
        raise FileNotFoundError(f"no result store at {path}: run `python -m benchmark run` first")
    store = Store(path, read_only=True)
    return ReportData(
        store_path=str(path),
        run_id=run_id,
        manifest=store.manifest(run_id),
        table=kpi_table(store, run_id),
        trajectories=store.trajectories(run_id),
        curves=store.learning_curves(run_id),
        policies=store.policies(run_id),
        out_dir=str(out_dir) if out_dir is not None else None,
    )


def ordered_controllers(names: Iterable[str]) -> list[str]:
    unique = set(names)
    known = [c for c in CONTROLLER_ORDER if c in unique]
    return known + sorted(unique - set(known))


def controller_palette(names: Iterable[str]) -> dict[str, tuple[float, float, float]]:
    """A fixed colour per controller, so a controller looks the same in every figure."""
    ordered = ordered_controllers(names)
    colours = sns.color_palette("tab10", n_colors=max(10, len(ordered)))
    fixed = {name: colours[i] for i, name in enumerate(CONTROLLER_ORDER)}
    spare = iter(colours[len(CONTROLLER_ORDER) :] + colours)
    return {name: fixed[name] if name in fixed else next(spare) for name in ordered}


def price_spreads(trajectories: pd.DataFrame) -> pd.Series:
    """Daily price spread (max - min) of every scenario of the run, largest first."""
    if trajectories.empty:
        return pd.Series(dtype=float)
    prices = trajectories.groupby("scenario")["price"]
    spread = (prices.max() - prices.min()).rename("spread")
    return spread.sort_values(ascending=False, kind="stable")


def default_day(trajectories: pd.DataFrame) -> str | None:
    """The most volatile scenario of the run: the largest daily price spread (ties: the first by name)."""
    spreads = price_spreads(trajectories)
    if spreads.empty:
        return None
    best = spreads.max()
    return sorted(spreads[spreads == best].index)[0]


def resolve_day(
    scenarios: Iterable[str], day: str | None, trajectories: pd.DataFrame | None = None
) -> str | None:
    """The scenario a report shows: ``day`` (a scenario name or its unique date suffix) or the default."""
    names = sorted(set(scenarios))
    if day is None:
        return default_day(trajectories) if trajectories is not None else (names[0] if names else None)
    if day in names:
        return day
    matches = [n for n in names if n.rsplit("/", 1)[-1] == day]
    if len(matches) == 1:
        return matches[0]
    listed = ", ".join(names) or "none"
    why = "is ambiguous" if matches else "is not a scenario of this run"
    raise ValueError(f"day {day!r} {why}; the run's scenarios: {listed}")


def currency_of(scenarios: Iterable[str]) -> str:
    """The price currency of the run's scenarios (from their market), or a neutral word when they differ."""
    from benchmark.scenarios import get_market

    currencies = set()
    for name in set(scenarios):
        try:
            currencies.add(get_market(name.split("/", 1)[0]).currency)
        except ValueError:
            currencies.add("?")
    return currencies.pop() if len(currencies) == 1 and "?" not in currencies else "currency"


def _meta(policies: pd.DataFrame) -> pd.DataFrame:
    """Policy meta as columns (scalar entries only: nested config dicts are kept out of tables)."""
    rows = []
    for _, row in policies.iterrows():
        try:
            meta = json.loads(row["meta"]) if isinstance(row["meta"], str) else dict(row["meta"] or {})
        except (TypeError, ValueError):
            meta = {}
        scalars = {k: v for k, v in meta.items() if isinstance(v, str | int | float | bool) or v is None}
        rows.append({"controller": row["controller"], "seed": row["seed"], "algo": row["algo"], **scalars})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------- statistics


def iqm_with_ci(
    values: Sequence[float],
    confidence: float = CONFIDENCE,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(IQM, low, high) across seeds: a percentile bootstrap of the interquartile mean.

    `benchmark.metrics.iqm_interval` (vectorised over resamples, so one interval per evaluation point is cheap).
    Fewer than two values give NaN bounds (no spread to resample).
    """
    v = np.asarray(values, dtype=float)
    if not np.isfinite(v).any():
        return math.nan, math.nan, math.nan
    return iqm_interval(v, confidence, n_resamples, seed)


def curve_band(curves: pd.DataFrame, column: str = "eval_return") -> pd.DataFrame:
    """Per controller and timestep: IQM across seeds, its 95 % bootstrap band and the number of seeds."""
    rows = []
    for (controller, steps), group in curves.groupby(["controller", "timesteps"], sort=True):
        centre, low, high = iqm_with_ci(group[column].to_numpy(dtype=float))
        rows.append(
            {
                "controller": controller,
                "timesteps": steps,
                "iqm": centre,
                "low": low,
                "high": high,
                "seeds": int(group["seed"].nunique()),
            }
        )
    return pd.DataFrame(rows, columns=["controller", "timesteps", "iqm", "low", "high", "seeds"])


def enmpc_cost_on(table: pd.DataFrame, scenarios: Sequence[str]) -> float | None:
    """eNMPC's mean daily cost on exactly these scenarios, if the run has an ok eNMPC cell on each of them."""
    ok = table[(table["controller"] == REFERENCE_CONTROLLER) & (table["status"] == "ok")]
    costs = ok.groupby("scenario")["cost"].mean()
    if not scenarios or any(s not in costs.index for s in scenarios):
        return None
    return float(costs.loc[list(scenarios)].mean())


def validation_days(policies: pd.DataFrame, controller: str) -> list[str]:
    """The validation days training evaluated on (policy meta), if every seed of the agent used the same."""
    days: set[tuple[str, ...]] = set()
    for _, row in policies[policies["controller"] == controller].iterrows():
        try:
            meta = json.loads(row["meta"]) if isinstance(row["meta"], str) else {}
        except ValueError:
            meta = {}
        if isinstance(meta.get("validation_days"), list):
            days.add(tuple(str(d) for d in meta["validation_days"]))
    return list(days.pop()) if len(days) == 1 else []


# --------------------------------------------------------------------------------------------- figure 1

# What the main panel of a learning curve shows, best first: validation capture, else (an older store, or
# training without the eNMPC bound) pooled validation savings, else the evaluation return of the oldest stores.
CURVE_SCORES = (
    ("eval_capture_pct", "validation capture [%]"),
    ("eval_savings_pct", "validation savings [%]\n(of the money at stake)"),
    ("eval_return", "evaluation return per day\n(scaled reward)"),
)
# The second row, first present: hours in path-constraint violation, else the terminal tank deviation.
FEASIBILITY_PANELS = (
    ("eval_violation_h", "path-constraint violation\n[h/day on validation days]"),
    ("eval_terminal_dev_pct", "|terminal tank deviation|\n[% of target]"),
)
CAPTURE_FLOOR_PCT = -100.0  # capture below this (untrained policies) is cut off at the panel's edge
STEADY_STATE_LABEL = "economic steady state (0 %)"
BOUND_LABEL = "eNMPC bound (100 %)"
NOT_CANDIDATE_LABEL = "before learning_starts: not a checkpoint"
CHECKPOINT_LABEL = "shipped checkpoint (best candidate)"
ENMPC_REFERENCE_LABEL = "eNMPC reference"


def _has_values(frame: pd.DataFrame, column: str) -> bool:
    return column in frame and bool(pd.to_numeric(frame[column], errors="coerce").notna().any())


def curve_score(curves: pd.DataFrame) -> tuple[str, str, str | None]:
    """(column, axis label, note) of the learning curves' main panel; the note says why it is not capture."""
    column, label = next(((c, lab) for c, lab in CURVE_SCORES if _has_values(curves, c)), CURVE_SCORES[-1])
    if column == "eval_capture_pct":
        return column, label, None
    why = (
        "the curves record no validation capture (`eval_capture_pct` absent: an older store)"
        if "eval_capture_pct" not in curves
        else "validation capture is undefined (`eval_capture_pct` all NaN: trained without the eNMPC bound)"
    )
    if column == "eval_savings_pct":
        return column, label, (
            f"The main panel shows pooled validation savings in % of the money at stake instead: {why}; "
            "0 % is the economic steady state, and there is no 100 % line."
        )
    return column, label, (
        f"The main panel shows the evaluation return (scaled reward), as in older reports: {why}, and "
        "there are no validation savings either."
    )


def feasibility_panel(curves: pd.DataFrame) -> tuple[str, str] | None:
    """The second row of the learning curves: what a reader needs to judge whether a high capture is feasible.

    Hours in path-constraint violation per validation day come first: capture is computed from the adjusted cost,
    which already prices the terminal tank deviation and counts a failed day as the whole money at stake lost,
    but path-constraint violations (purity, reboiler ΔT, holdups) are not priced, so a policy can gain capture by
    violating them and only this panel shows it. The terminal tank deviation is the fallback. Curves of older
    stores have neither; they keep their evaluation-cost panel (`eval_cost`).
    """
    for column, label in FEASIBILITY_PANELS:
        if _has_values(curves, column):
            return column, label
    return None


def _candidates(data: pd.DataFrame) -> np.ndarray | None:
    """Per row: may the evaluation be shipped as checkpoint (after learning_starts)? None if not recorded."""
    if "candidate" not in data or data["candidate"].isna().all():
        return None
    return np.array([True if pd.isna(v) else bool(v) for v in data["candidate"]], dtype=bool)


def _shipped_checkpoints(policies: pd.DataFrame | None) -> dict[tuple[str, int], float]:
    """(controller, seed) -> timesteps of the checkpoint the store ships (policy meta ``best_timesteps``)."""
    if policies is None or policies.empty:
        return {}
    meta = _meta(policies)
    if "best_timesteps" not in meta:
        return {}
    meta = meta.dropna(subset=["best_timesteps"])
    rows = zip(meta["controller"], meta["seed"], meta["best_timesteps"], strict=True)
    return {(str(controller), int(seed)): float(steps) for controller, seed, steps in rows}


def _draw_curves(ax: plt.Axes, data: pd.DataFrame, column: str, colour: object) -> None:
    """Thin per-seed lines (open circles: evaluations before learning_starts), thick IQM with its band."""
    for _, seed_curve in data.groupby("seed"):
        ax.plot(seed_curve["timesteps"], seed_curve[column], color=colour, alpha=0.35, lw=0.9)
        flags = _candidates(seed_curve)
        if flags is not None and not flags.all():
            early = seed_curve[~flags]
            ax.plot(early["timesteps"], early[column], "o", mfc="white", mec=colour, ms=4, alpha=0.8)
    band = curve_band(data, column)
    ax.plot(band["timesteps"], band["iqm"], color=colour, lw=2.2)
    ax.fill_between(band["timesteps"], band["low"], band["high"], color=colour, alpha=0.25, lw=0)


def _shade_not_candidate(ax: plt.Axes, data: pd.DataFrame) -> bool:
    """Shade the steps up to the last evaluation that is no checkpoint candidate; True if there is one."""
    flags = _candidates(data)
    if flags is None or flags.all():
        return False
    start, end = float(data["timesteps"].min()), float(data.loc[~flags, "timesteps"].max())
    if end > start:
        ax.axvspan(start, end, color="0.6", alpha=0.18, lw=0, zorder=0, label=NOT_CANDIDATE_LABEL)
    return True


def _mark_checkpoints(
    ax: plt.Axes, data: pd.DataFrame, column: str, agent: str, shipped: Mapping[tuple[str, int], float], colour: object
) -> int:
    """A star on each seed's curve at its shipped checkpoint; returns how many seeds have one."""
    marked = 0
    for seed, seed_curve in data.groupby("seed"):
        steps = shipped.get((agent, int(seed)))
        curve = seed_curve.dropna(subset=[column]).sort_values("timesteps")
        if steps is None or curve.empty:
            continue
        value = float(np.interp(steps, curve["timesteps"].to_numpy(float), curve[column].to_numpy(float)))
        ax.plot([steps], [value], "*", color=colour, mec="black", mew=0.6, ms=11, ls="none", zorder=5,
                label=CHECKPOINT_LABEL)
        marked += 1
    return marked


def _score_references(ax: plt.Axes, column: str) -> None:
    """The 0 % (economic steady state) and, for capture, 100 % (eNMPC bound) lines of the main panel."""
    if column in ("eval_capture_pct", "eval_savings_pct"):
        ax.axhline(0.0, color="0.25", ls=":", lw=1.4, label=STEADY_STATE_LABEL)
    if column == "eval_capture_pct":
        ax.axhline(100.0, color="black", ls="--", lw=1.3, label=BOUND_LABEL)


def _capture_limits(values: pd.Series) -> tuple[tuple[float, float], bool]:
    """y range of the capture panel: 0 and 100 always in view, very negative capture cut off; True if cut."""
    v = pd.to_numeric(values, errors="coerce").to_numpy(float)
    v = v[np.isfinite(v)]
    low, high = (float(v.min()), float(v.max())) if v.size else (0.0, 100.0)
    bottom = min(-10.0, max(low, CAPTURE_FLOOR_PCT))
    top = max(110.0, high)
    pad = 0.04 * (top - bottom)
    return (bottom - pad, top + pad), low < CAPTURE_FLOOR_PCT


def _curve_panels(curves: pd.DataFrame, agents: Sequence[str], policies: pd.DataFrame | None) -> list[tuple[str, str]]:
    score, label, _ = curve_score(curves)
    panels = [(score, label)]
    second = feasibility_panel(curves)
    if second is not None:
        panels.append(second)
    elif _has_values(curves, "eval_cost"):
        days = [d for a in agents for d in (validation_days(policies, a) if policies is not None else [])]
        panels.append(("eval_cost", f"evaluation cost per day\n[{currency_of(days) if days else 'currency'}]"))
    return panels


_CHECKPOINT_HANDLE = Line2D([], [], marker="*", color="grey", mec="black", mew=0.6, ms=11, ls="none",
                            label=CHECKPOINT_LABEL)


def _curve_legend(fig: Figure, axes: np.ndarray) -> None:
    """The generic line styles, then every labelled artist of the panels once (agents' colours are in titles)."""
    handles: list[object] = [
        Line2D([], [], color="grey", alpha=0.5, lw=0.9, label="single seed"),
        Line2D([], [], color="grey", lw=2.2, label="IQM across seeds"),
        plt.Rectangle((0, 0), 1, 1, color="grey", alpha=0.25, label="95 % bootstrap CI"),
    ]
    seen: set[str] = set()
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in seen:
                seen.add(label)
                handles.append(_CHECKPOINT_HANDLE if label == CHECKPOINT_LABEL else handle)
    fig.legend(handles=handles, loc="outside right upper", frameon=False)


def learning_curve_figure(
    curves: pd.DataFrame, table: pd.DataFrame | None = None, policies: pd.DataFrame | None = None
) -> tuple[Figure, list[str]] | None:
    """Validation capture [%] against training steps, one column per agent; below it the feasibility panel.

    Capture is the share of the eNMPC perfect-information saving over the economic steady state on the fixed
    validation days (0 % and 100 % are drawn). Thin lines: single seeds; thick: IQM across seeds with its 95 %
    bootstrap band; stars: each seed's shipped checkpoint (policy meta ``best_timesteps``); grey span and open
    circles: evaluations before ``learning_starts``, which are never shipped. Older stores fall back to pooled
    savings, then to the evaluation return (`curve_score`); the second row is `feasibility_panel` (older
    stores: evaluation cost, with eNMPC's cost on the same days when the run has it). Returns the figure and the
    notes on what is drawn and why.
    """
    if curves.empty:
        return None
    agents = ordered_controllers(curves["controller"])
    palette = controller_palette(agents)
    panels = _curve_panels(curves, agents, policies)
    shipped = _shipped_checkpoints(policies)
    fig, axes = plt.subplots(
        len(panels),
        len(agents),
        figsize=(5.2 * len(agents) + 2.2, 3.4 * len(panels)),
        squeeze=False,
        sharex="col",
        sharey="row",  # the agents are compared on the same scale
        layout="constrained",
    )
    notes = _score_notes(curves, panels)
    for j, agent in enumerate(agents):
        data = curves[curves["controller"] == agent].sort_values(["seed", "timesteps"])
        for i, (column, ylabel) in enumerate(panels):
            notes += _curve_panel(axes[i, j], data, column, agent, palette[agent], shipped, table, policies, i == 0)
            if i == 0:
                n_seeds = data["seed"].nunique()
                axes[i, j].set_title(f"{agent} ({n_seeds} seed{'s' if n_seeds != 1 else ''})")
            if j == 0:
                axes[i, j].set_ylabel(ylabel)
            if i == len(panels) - 1:
                axes[i, j].set_xlabel("training steps [15-min plant steps]")
    if panels[0][0] == "eval_capture_pct":
        limits, cut = _capture_limits(curves["eval_capture_pct"])
        axes[0, 0].set_ylim(*limits)
        if cut:
            notes.append(f"Capture below {CAPTURE_FLOOR_PCT:g} % (early, untrained policies) is cut off at the "
                         "lower edge of the capture panel.")
    _curve_legend(fig, axes)
    return fig, list(dict.fromkeys(notes))


def _score_notes(curves: pd.DataFrame, panels: Sequence[tuple[str, str]]) -> list[str]:
    _, _, fallback = curve_score(curves)
    notes = [fallback] if fallback else []
    second = panels[1][0] if len(panels) > 1 else None
    if second == "eval_violation_h":
        notes.append("Second row: hours per validation day in violation of the path constraints, which capture "
                     "does not price (it prices the terminal tank deviation): a high capture is feasible only "
                     "with little violation.")
    elif second == "eval_terminal_dev_pct":
        notes.append("Second row: the mean |terminal tank deviation| on the validation days (the curves record "
                     "no path-constraint violation time).")
    return notes


def _curve_panel(
    ax: plt.Axes,
    data: pd.DataFrame,
    column: str,
    agent: str,
    colour: object,
    shipped: Mapping[tuple[str, int], float],
    table: pd.DataFrame | None,
    policies: pd.DataFrame | None,
    main: bool,
) -> list[str]:
    """Draw one agent's panel of ``column`` (``main``: the score panel, which carries the notes)."""
    notes: list[str] = []
    early = _shade_not_candidate(ax, data)
    _draw_curves(ax, data, column, colour)
    _score_references(ax, column)
    if column in ("eval_return", "eval_cost"):
        ref = _curve_reference(data, column, agent, table, policies)
        if ref is not None:
            ax.axhline(ref[0], color="black", ls="--", lw=1.3, label=ENMPC_REFERENCE_LABEL)
        notes.append(ref[1] if ref is not None else _missing_reference_note(column, agent))
    marked = _mark_checkpoints(ax, data, column, agent, shipped, colour)
    if not _has_values(data, column):  # a mixed run: this agent's curves come from an older version
        ax.text(0.5, 0.5, f"no {column} recorded", transform=ax.transAxes, ha="center", va="center", color="0.4")
        ax.set_xlim(float(data["timesteps"].min()), float(data["timesteps"].max()) or 1.0)
    if main:
        if not _has_values(data, column):
            notes.append(f"{agent}: its curves record no `{column}` (trained by an older version): no lines.")
        n_seeds = data["seed"].nunique()
        notes.append(
            f"{agent}: stars mark the shipped checkpoint of {marked} of {n_seeds} seed(s) (policy meta "
            "`best_timesteps`)." if marked else
            f"{agent}: no policy meta with `best_timesteps`, so the shipped checkpoints are not marked."
        )
        if early:
            notes.append(f"{agent}: the grey span and open circles are evaluations before `learning_starts` "
                         "(the untrained policy): they start the curve but are never shipped.")
    ax.xaxis.set_major_formatter(FuncFormatter(_thousands))
    return notes


def _thousands(value: float, _pos: object = None) -> str:
    return f"{value / 1000:g}k" if abs(value) >= 1000 else f"{value:g}"


def _curve_reference(
    data: pd.DataFrame, column: str, agent: str, table: pd.DataFrame | None, policies: pd.DataFrame | None
) -> tuple[float, str] | None:
    if column == "eval_return":
        for ref_col in REFERENCE_RETURN_COLUMNS:
            if ref_col in data and data[ref_col].notna().any():
                value = float(data[ref_col].dropna().median())
                return value, f"{agent}: the dashed line is the `{ref_col}` recorded with the learning curve."
        return None
    if column == "eval_cost" and table is not None and policies is not None:
        days = validation_days(policies, agent)
        value = enmpc_cost_on(table, days) if days else None
        if value is not None:
            return value, (
                f"{agent}: the dashed line in the cost panel is eNMPC's mean cost on the same "
                f"validation days ({', '.join(days)}), from this run."
            )
    return None


def _missing_reference_note(column: str, agent: str) -> str:
    if column == "eval_return":
        return (
            f"{agent}: no eNMPC return reference is drawn: the curve records none (`enmpc_return`), and "
            "the returns (scaled rewards with penalties, on validation days) are not comparable with the "
            "costs of this run's days."
        )
    return (
        f"{agent}: no eNMPC reference in the cost panel: the run has no eNMPC cell on each of the agent's "
        "validation days."
    )


# --------------------------------------------------------------------------------------------- day figures


def day_trajectories(trajectories: pd.DataFrame, day: str) -> tuple[pd.DataFrame, dict[str, int]]:
    """The rows of one scenario, one cell per controller (its lowest seed), and which seed was taken."""
    rows = trajectories[trajectories["scenario"] == day]
    seeds = rows.groupby("controller")["seed"].min().to_dict()
    keep = rows[[seeds[c] == s for c, s in zip(rows["controller"], rows["seed"], strict=True)]]
    return keep.sort_values(["controller", "step"]), seeds


def _interval_hours(traj: pd.DataFrame) -> tuple[np.ndarray, float]:
    t = traj["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 900.0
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


# --------------------------------------------------------------------------------------------- KPI tables


def _ci_text(value: float, low: float, high: float, digits: int) -> str:
    if not math.isfinite(value):
        return "–"
    if not (math.isfinite(low) and math.isfinite(high)):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def kpi_summary(table: pd.DataFrame, currency: str = "currency") -> pd.DataFrame:
    """Per controller across the run's days and seeds: IQM [95 % CI] of cost, savings against the economic steady
    state and capture of the bound's saving (CIs only with at least ten days), the per-day means of the violation
    integrals, terminal deviations, solver failures, and on how many days the controller beat the bound (which
    flags the day suspicious)."""
    ok = table[table["status"] == "ok"]
    if ok.empty:
        return pd.DataFrame()
    stats = aggregate(table).set_index("controller")
    has_bound = bool(table["bound_cost"].notna().any())
    # Per controller, the days on which some seed of it beat the bound (those days are flagged suspicious).
    beaten = suspicious_days(table)
    beaters = beaten.groupby("controller")["day"].nunique() if len(beaten) else pd.Series(dtype=int)
    rows = []
    for controller in ordered_controllers(stats.index):
        s = stats.loc[controller]
        cells = ok[ok["controller"] == controller]
        row: dict[str, object] = {
            "controller": controller,
            "ok cells": f"{len(cells)} / {int((table['controller'] == controller).sum())}",
            "days × seeds": f"{int(s['days'])} × {int(s['seeds'])}",
            f"cost [{currency}/day]": _ci_text(s["cost_iqm"], s["cost_ci_low"], s["cost_ci_high"], 1),
            "savings vs economic steady state [%]": _ci_text(
                s["savings_pct_iqm"], s["savings_pct_ci_low"], s["savings_pct_ci_high"], 2
            ),
            "capture [%]": _ci_text(s["capture_pct_iqm"], s["capture_pct_ci_low"], s["capture_pct_ci_high"], 1),
        }
        for c in PATH_CONSTRAINTS:
            col = f"viol_{c.name}_integral"
            row[f"{c.name} violation [{c.unit}·h/day]"] = float(cells[col].mean()) / 3600.0
        row["|terminal tank dev| [%]"] = float(cells["terminal_dev_pct"].abs().mean())
        row["|terminal sump dev| [mol]"] = float(cells["terminal_sump_dev_mol"].abs().mean())
        row["solver failures [steps]"] = int(cells["solver_failures"].sum())
        row["days beating the bound"] = int(beaters.get(controller, 0)) if has_bound else "–"
        rows.append(row)
    return pd.DataFrame(rows).set_index("controller")


def savings_pivot(table: pd.DataFrame) -> pd.DataFrame:
    """Savings vs the economic steady state [%] per day (rows) and controller (columns), mean over seeds, with the
    day's opportunity (reference − bound adjusted cost, mean over seeds) and whether it is suspicious."""
    ok = table[table["status"] == "ok"]
    if ok.empty:
        return pd.DataFrame()
    pivot = ok.pivot_table(index="scenario", columns="controller", values="savings_pct", aggfunc="mean")
    pivot = pivot.loc[:, ordered_controllers(pivot.columns)]
    opportunity = (table["reference_cost"] - table["bound_cost"]).groupby(table["scenario"]).mean()
    pivot.insert(len(pivot.columns), "opportunity", opportunity.reindex(pivot.index).to_numpy())
    flagged = set(ok.loc[ok["suspicious"].astype(bool), "scenario"])
    pivot.insert(len(pivot.columns), "suspicious", [s in flagged for s in pivot.index])
    pivot.columns.name = None
    return pivot


def suspicious_days(table: pd.DataFrame) -> pd.DataFrame:
    """Days on which a controller beat the bound (eNMPC with perfect information): who, by how much.

    A cell beats the bound when its adjusted cost is below the day's bound cost by more than the tolerance of
    `benchmark.metrics.derive_relative_kpis` (which flags the day ``suspicious``); the bound's own cells do not.
    """
    ok = table[(table["status"] == "ok") & table["suspicious"].astype(bool)]
    bound = ok["bound_cost"].astype(float)
    tolerance = BOUND_TOLERANCE * np.maximum(1.0, bound.abs())
    beaters = ok[(ok["controller"] != REFERENCE_CONTROLLER) & (ok["adjusted_cost"] < bound - tolerance)]
    rows = [
        {
            "day": b["scenario"],
            "controller": b["controller"],
            "seed": b["seed"],
            "adjusted cost": b["adjusted_cost"],
            "bound cost": b["bound_cost"],
            "capture [%]": b["capture_pct"],
        }
        for _, b in beaters.iterrows()
    ]
    return pd.DataFrame(rows, columns=["day", "controller", "seed", "adjusted cost", "bound cost", "capture [%]"])


def _styled(frame: pd.DataFrame, caption: str, precision: int = 3, highlight: str | None = None):
    styler = frame.style.format(precision=precision, na_rep="–", thousands=None).set_caption(caption)
    flags = [c for c in frame.columns if frame[c].dtype == bool]
    if flags:
        styler = styler.format(lambda v: "yes" if v else "", subset=flags)
    if highlight is not None and highlight in frame:

        def mark(row: pd.Series) -> list[str]:
            return ["background-color: #fde2e1" if bool(row[highlight]) else "" for _ in row]

        styler = styler.apply(mark, axis=1)
    return styler.set_table_styles(
        [
            {"selector": "caption", "props": "caption-side: top; font-weight: bold; text-align: left;"},
            {"selector": "th, td", "props": "padding: 2px 8px; text-align: right;"},
        ]
    )


# --------------------------------------------------------------------------------------------- compute


def decision_times(trajectories: pd.DataFrame) -> pd.DataFrame:
    """Per controller: the per-decision wall time of act() (for RL agents: policy inference, plus the tracking
    LMPC for rl_lmpc), in ms; ``solves`` counts the decisions that solved something (the others looked a stored
    plan up), and the median over those is given apart."""
    if trajectories.empty:
        return pd.DataFrame()
    kinds = {"direct_rl": "policy inference", "rl_lmpc": "policy inference + tracking LMPC"}
    rows = []
    for controller in ordered_controllers(trajectories["controller"]):
        cells = trajectories[trajectories["controller"] == controller]
        t = cells["solve_time_s"].to_numpy(dtype=float)
        t = t[np.isfinite(t)]
        if t.size == 0:
            continue
        n_days = max(1, len(cells[["scenario", "seed"]].drop_duplicates()))
        solved = (
            np.array([True if pd.isna(v) else bool(v) for v in cells["solved"]], dtype=bool)
            if "solved" in cells
            else np.ones(len(cells), dtype=bool)
        )
        t_solved = cells["solve_time_s"].to_numpy(dtype=float)[solved]
        t_solved = t_solved[np.isfinite(t_solved)]
        rows.append(
            {
                "controller": controller,
                "decisions": t.size,
                "solves": int(solved.sum()),
                "median over solves [ms]": 1e3 * np.median(t_solved) if t_solved.size else math.nan,
                "median [ms]": 1e3 * np.median(t),
                "p95 [ms]": 1e3 * np.percentile(t, 95),
                "max [ms]": 1e3 * t.max(),
                "per day [s]": float(t.sum()) / n_days,
                "kind": kinds.get(controller, "optimisation / rule"),
            }
        )
    return pd.DataFrame(rows).set_index("controller")


def training_costs(policies: pd.DataFrame, curves: pd.DataFrame) -> pd.DataFrame:
    """Training cost of each RL agent and seed: the policy meta's record, else the curve's last wall time."""
    meta = _meta(policies) if not policies.empty else pd.DataFrame(columns=["controller", "seed"])
    rows = meta.to_dict("records")
    seen = {(r["controller"], r["seed"]) for r in rows}
    if not curves.empty and "wall_time_s" in curves:
        for (controller, seed), curve in curves.groupby(["controller", "seed"]):
            last = curve.sort_values("timesteps").iloc[-1]
            if (controller, seed) in seen:
                row = next(r for r in rows if (r["controller"], r["seed"]) == (controller, seed))
                row.setdefault("wall_time_s", last["wall_time_s"])
                if pd.isna(row.get("wall_time_s")):
                    row["wall_time_s"] = last["wall_time_s"]
            else:
                extra = {"train_time_s": last["train_time_s"]} if "train_time_s" in curve else {}
                rows.append(
                    {
                        "controller": controller,
                        "seed": seed,
                        "timesteps": int(last["timesteps"]),
                        "wall_time_s": float(last["wall_time_s"]),
                        **extra,
                        "source": "learning curve",
                    }
                )
    if not rows:
        return pd.DataFrame()
    frame = pd.DataFrame(rows)
    if "source" not in frame:
        frame["source"] = "policy meta"
    frame["source"] = frame["source"].fillna("policy meta")
    front = [
        c
        for c in (
            "controller",
            "seed",
            "algo",
            "timesteps",
            "best_timesteps",
            "wall_time_s",
            "eval_time_s",
            "train_time_s",
            "interrupted",
            "source",
        )
        if c in frame
    ]
    return frame.loc[:, [*front, *[c for c in frame if c not in front]]].sort_values(["controller", "seed"])


def _policy_meta(policies: pd.DataFrame | None) -> dict[tuple[str, int], dict]:
    """(controller, seed) -> the full policy meta (nested config included); unreadable meta gives {}."""
    out: dict[tuple[str, int], dict] = {}
    if policies is None or policies.empty:
        return out
    for _, row in policies.iterrows():
        try:
            meta = json.loads(row["meta"]) if isinstance(row["meta"], str) else dict(row["meta"] or {})
        except (TypeError, ValueError):
            meta = {}
        out[(str(row["controller"]), int(row["seed"]))] = meta
    return out


def _step_budget(meta: Mapping[str, object], curve: pd.DataFrame) -> float:
    """The steps a seed was given: the budget asked (``config.steps``), else the steps taken, else the curve's end.

    An interrupted run is censored at the budget it was asked for, not at where it stopped."""
    config = meta.get("config")
    asked = _finite(config.get("steps")) if isinstance(config, Mapping) else None
    taken = _finite(meta.get("timesteps"))
    return next((v for v in (asked, taken) if v is not None), float(curve["timesteps"].max()))


def _best_and_final(meta: Mapping[str, object], curve: pd.DataFrame) -> tuple[float, float]:
    """Validation capture of the shipped (best candidate) checkpoint and of the final policy: the policy meta's,
    else from the curve (best over the candidate evaluations, all of them when candidates are not recorded)."""
    capture = curve["eval_capture_pct"].to_numpy(float)
    flags = _candidates(curve)
    pool = capture[flags] if flags is not None and flags.any() else capture
    from_curve = (float(np.nanmax(pool)) if np.isfinite(pool).any() else math.nan, float(capture[-1]))
    best, final = _finite(meta.get("best_capture_pct")), _finite(meta.get("final_capture_pct"))
    return (from_curve[0] if best is None else best), (from_curve[1] if final is None else final)


def _finite(value: object) -> float | None:
    """A finite number as float, else None (JSON meta may hold anything)."""
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def sample_efficiency_seeds(policies: pd.DataFrame | None, curves: pd.DataFrame) -> pd.DataFrame:
    """Per RL agent and seed: steps to 50 % and 80 % validation capture (`agents.training.sample_efficiency`: the
    first evaluation whose 3-evaluation rolling mean reaches the level; never → the step budget, flagged
    censored), the budget, and the best and final validation capture.

    Empty when the curves record no capture (an older store); seeds trained without the bound (capture all NaN)
    are left out, since every level would look censored for a reason that is not the agent's."""
    if curves.empty or not _has_values(curves, "eval_capture_pct"):
        return pd.DataFrame()
    from agents.training import sample_efficiency  # torch and SB3: only when there is something to compute

    meta = _policy_meta(policies)
    rows = []
    for (controller, seed), curve in curves.groupby(["controller", "seed"], sort=True):
        curve = curve.sort_values("timesteps")
        curve = curve.assign(eval_capture_pct=pd.to_numeric(curve["eval_capture_pct"], errors="coerce"))
        if not curve["eval_capture_pct"].notna().any():
            continue
        m = meta.get((str(controller), int(seed)), {})
        budget = _step_budget(m, curve)
        best, final = _best_and_final(m, curve)
        rows.append({"controller": controller, "seed": int(seed), "budget": budget,
                     **sample_efficiency(curve, budget), "best_capture_pct": best, "final_capture_pct": final})
    return pd.DataFrame(rows)


def _steps_levels(seeds: pd.DataFrame) -> list[str]:
    """The capture levels of a `sample_efficiency_seeds` frame, as its ``steps_to_<level>`` suffixes."""
    return [c.removeprefix("steps_to_") for c in seeds if c.startswith("steps_to_") and not c.endswith("_censored")]


def _budget_text(budgets: pd.Series) -> str:
    low, high = float(budgets.min()), float(budgets.max())
    return f"{low:.0f}" if low == high else f"{low:.0f}–{high:.0f}"


def sample_efficiency_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per RL agent, from `sample_efficiency_seeds`: IQM across seeds [95 % bootstrap CI] of the steps to each
    capture level (censored seeds enter at their budget, so a censored IQM is a lower bound), how many seeds are
    censored, and the IQM of the best and final validation capture."""
    if seeds.empty:
        return pd.DataFrame()
    rows = []
    for controller in ordered_controllers(seeds["controller"]):
        group = seeds[seeds["controller"] == controller]
        row: dict[str, object] = {"controller": controller, "seeds": len(group), "budget [steps]": _budget_text(
            group["budget"])}
        for level in _steps_levels(seeds):
            row[f"steps to {level} % IQM [95 % CI]"] = _ci_text(*iqm_with_ci(group[f"steps_to_{level}"]), 0)
            row[f"censored at {level} %"] = int(group[f"steps_to_{level}_censored"].astype(bool).sum())
        row["best validation capture IQM [%]"] = _ci_text(*iqm_with_ci(group["best_capture_pct"]), 1)
        row["final validation capture IQM [%]"] = _ci_text(*iqm_with_ci(group["final_capture_pct"]), 1)
        rows.append(row)
    return pd.DataFrame(rows).set_index("controller")


def _time_unit(seconds: float) -> tuple[float, str]:
    """A readable unit for a duration: s below 2 min, min below 2 h, else h."""
    if seconds < 120.0:
        return 1.0, "s"
    return (60.0, "min") if seconds < 7200.0 else (3600.0, "h")


def compute_figure(trajectories: pd.DataFrame, training: pd.DataFrame | None = None) -> Figure | None:
    """Left: per-decision time of every controller (box + points, log scale). Right: RL training wall time."""
    if trajectories.empty:
        return None
    controllers = ordered_controllers(trajectories["controller"])
    palette = controller_palette(controllers)
    has_training = training is not None and not training.empty and "wall_time_s" in training
    ncols = 2 if has_training else 1
    height = max(3.2, 0.55 * len(controllers) + 1.6)
    fig, axes = plt.subplots(
        1,
        ncols,
        figsize=(12.5 if has_training else 9, height),
        layout="constrained",
        squeeze=False,
        gridspec_kw={"width_ratios": [2.2, 1] if has_training else [1]},
    )
    ax = axes[0, 0]
    data = trajectories[["controller", "solve_time_s"]].copy()
    data["decision time [s]"] = data["solve_time_s"].clip(lower=MIN_TIME_S)
    sns.boxplot(
        data=data,
        y="controller",
        x="decision time [s]",
        hue="controller",
        order=controllers,
        hue_order=controllers,
        palette=palette,
        showfliers=False,
        ax=ax,
        legend=False,
        width=0.6,
        boxprops={"alpha": 0.55},
    )
    # A readable cloud: at most 600 points a controller (the box shows the full distribution).
    sample = pd.concat([g.sample(min(len(g), 600), random_state=0) for _, g in data.groupby("controller")])
    sns.stripplot(
        data=sample,
        y="controller",
        x="decision time [s]",
        hue="controller",
        order=controllers,
        hue_order=controllers,
        palette=palette,
        size=2.2,
        alpha=0.45,
        jitter=0.25,
        ax=ax,
        legend=False,
    )
    ax.set_xscale("log")
    ax.set_xlabel("wall time of one decision, act() [s] (log scale)")
    ax.set_ylabel("")
    rl = [c for c in controllers if c in trained_controller_names()]
    ax.set_title("decision time per 15-min step" + ("\n(RL agents: policy inference)" if rl else ""))
    if has_training:
        ax_t = axes[0, 1]
        t = training.dropna(subset=["wall_time_s"])
        agents = ordered_controllers(t["controller"])
        t_palette = controller_palette(set(controllers) | set(agents))
        means = t.groupby("controller")["wall_time_s"].mean().reindex(agents)
        divisor, unit = _time_unit(float(t["wall_time_s"].max()))
        ax_t.barh(
            agents, means.to_numpy() / divisor, color=[t_palette[a] for a in agents], alpha=0.6, height=0.6
        )
        for i, a in enumerate(agents):
            points = t.loc[t["controller"] == a, "wall_time_s"].to_numpy() / divisor
            ax_t.plot(points, np.full(points.size, i), "o", color="black", ms=4)
        ax_t.set_xlabel(f"training wall time [{unit}]\n(bar: mean, dots: seeds)")
        ax_t.set_title("training cost of the RL agents")
        ax_t.invert_yaxis()
    return fig


# --------------------------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class NamedFigure:
    """A figure and the file stem it is saved under (``fig_<name>.png``)."""

    name: str
    figure: Figure


Item = str | pd.DataFrame | NamedFigure | object  # str = markdown; Styler and others are shown as they are


def _fmt_time(epoch: object) -> str:
    try:
        return datetime.fromtimestamp(float(epoch), tz=UTC).strftime("%Y-%m-%d %H:%M UTC")
    except (TypeError, ValueError, OverflowError):
        return "unknown"


def experiment_role(exp: dict, role: str, default: str | None) -> str | None:
    """The controller a run's experiment names for ``role`` (a stored None: the run skipped it)."""
    spec = exp.get(role, default)
    return spec.get("name", default) if isinstance(spec, dict) else spec


def header_section(data: ReportData) -> list[Item]:
    m, table = data.manifest, data.table
    exp = m.get("experiment", {}) if isinstance(m.get("experiment"), dict) else {}
    controllers = exp.get("controllers", [])
    names = [c.get("name", "?") if isinstance(c, dict) else str(c) for c in controllers]
    machine = m.get("machine", {}) or {}
    n_ok = int((table["status"] == "ok").sum()) if len(table) else 0
    lines = [
        f"**Run** `{data.run_id}` in `{data.store_path}`, started {_fmt_time(m.get('started_at'))}.",
        "",
        f"- experiment: `{exp.get('name', '?')}`; controllers: {', '.join(f'`{n}`' for n in names) or '?'}; "
        f"scenario sets: {', '.join(map(str, exp.get('scenarios', []))) or '?'}; "
        f"seeds: {exp.get('seeds', '?')}; forecast: {exp.get('forecast', '?')}",
        f"- cells: **{len(table)}** ({n_ok} ok, {len(table) - n_ok} failed) on "
        f"{table['scenario'].nunique() if len(table) else 0} days",
        f"- reference: `{experiment_role(exp, 'reference', 'steady_state')}` (operating point "
        f"{exp.get('operating_point', '?')}); bound: `{experiment_role(exp, 'bound', REFERENCE_CONTROLLER) or 'none'}`",
        f"- code version `{m.get('code_version', '?')}`, git revision `{m.get('git') or 'unknown'}`",
        f"- machine: {machine.get('platform', '?')}, {machine.get('cpus', '?')} CPUs, "
        f"Python {machine.get('python', '?')}; "
        f"executor `{m.get('executor', '?')}` with {m.get('jobs', '?')} job(s)",
        f"- solvers: {', '.join(f'{k}: {v}' for k, v in (m.get('solvers') or {}).items()) or '?'}",
        f"- this report was executed by Python {sys.version.split()[0]} at `{sys.executable}`",
    ]
    items: list[Item] = ["\n".join(lines)]
    versions = m.get("versions") or {}
    if versions:
        frame = pd.DataFrame([versions], index=["version"]).fillna("–")
        items.append(frame.style.set_caption("Package versions of the run"))
    failed = table[table["status"] != "ok"] if len(table) else table
    if len(failed):
        errors = failed.loc[:, ["controller", "scenario", "seed", "status", "error"]].reset_index(drop=True)
        errors["error"] = errors["error"].fillna("").str.slice(0, 300)
        items.append(
            errors.style.set_caption(f"Failed cells ({len(failed)})")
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
            f"No RL learning curves in this run: run `python -m benchmark train --agent direct_rl "
            f"--run-id {data.run_id}` (or `--agent rl_lmpc`) to train agents and store their curves."
        ]
    fig, notes = result
    return [NamedFigure("learning_curves", fig), "\n".join(f"- {n}" for n in notes)]


def _no_day(data: ReportData) -> str:
    return (
        f"No trajectories in run `{data.run_id}`, so there is no day to show: run "
        f"`python -m benchmark run --run-id {data.run_id} --controller ...` first."
    )


def day_power_section(data: ReportData, day: str | None) -> list[Item]:
    if day is None:
        return [_no_day(data)]
    spread = price_spreads(data.trajectories).get(day, math.nan)
    fig = day_power_figure(data.trajectories, day, currency_of(data.trajectories["scenario"]), data.table)
    if fig is None:
        return [f"No trajectories for day `{day}` in this run."]
    return [
        f"Day **{day}** (daily price spread {spread:.1f} {currency_of([day])}/MWh).",
        NamedFigure("day_power", fig),
    ]


def day_constraints_section(data: ReportData, day: str | None) -> list[Item]:
    if day is None:
        return [_no_day(data)]
    fig = day_constraints_figure(data.trajectories, day, data.table)
    if fig is None:
        return [f"No trajectories for day `{day}` in this run."]
    return [NamedFigure("day_constraints", fig)]


def kpi_section(data: ReportData) -> list[Item]:
    currency = currency_of(data.table["scenario"]) if len(data.table) else "currency"
    summary = kpi_summary(data.table, currency)
    if summary.empty:
        return ["No finished (ok) cells in this run, so there are no KPIs to show."]
    items: list[Item] = [
        _styled(
            summary,
            "KPIs per controller across the run's days: IQM [95 % CI] (CI only with at least 10 days); "
            "violations, terminal deviations: mean per day",
            precision=3,
        )
    ]
    pivot = savings_pivot(data.table)
    items.append(
        _styled(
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
            _styled(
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
            _styled(times, "Decision time per controller (wall time of act())", precision=3),
        ]
    if training.empty:
        items.append(
            "No RL training records in this run (no stored policies or learning curves with "
            "`wall_time_s`), so there is no training cost to show."
        )
    else:
        items.append(
            _styled(training.reset_index(drop=True), "Training cost of the RL agents [s]", precision=1).hide(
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
    from agents.training import ROLLING_EVALUATIONS

    levels = _steps_levels(seeds)
    names = {f"steps_to_{lv}": f"steps to {lv} %" for lv in levels}
    names |= {f"steps_to_{lv}_censored": f"censored at {lv} %" for lv in levels}
    names |= {"budget": "budget [steps]", "best_capture_pct": "best capture [%]", "final_capture_pct":
              "final capture [%]"}
    return [
        _styled(sample_efficiency_table(seeds), "Sample efficiency of the RL agents: IQM across seeds [95 % "
                "bootstrap CI] of the training steps to 50 % and 80 % validation capture", precision=1),
        CENSORING_NOTE.format(window=ROLLING_EVALUATIONS),
        _styled(_whole_steps(seeds, levels).rename(columns=names), "Sample efficiency per seed (censored: level "
                "never reached, counted at the budget)", precision=1).hide(axis="index"),
    ]


# --------------------------------------------------------------------------------------------- display


def figure_png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=FIGURE_DPI, bbox_inches="tight")
    return buffer.getvalue()


def show(items: Iterable[Item], out_dir: str | Path | None = None) -> None:
    """Display items in a notebook: markdown, HTML tables and PNG figures (saved as ``fig_<name>.png``)."""
    from IPython.display import HTML, Image, Markdown, display

    for item in items:
        if isinstance(item, NamedFigure):
            png = figure_png(item.figure)
            plt.close(item.figure)
            if out_dir is not None:
                (Path(out_dir) / f"fig_{item.name}.png").write_bytes(png)
            display(Image(data=png, format="png"))
        elif isinstance(item, str):
            display(Markdown(item))
        elif isinstance(item, pd.DataFrame) or hasattr(item, "to_html"):
            display(HTML(item.to_html()))
        else:
            display(item)
