"""The learning-curve figure of the RL agents: validation capture (or an older store's fallback score) against
training steps, one column per agent, with the feasibility row below, the shipped checkpoints and the eNMPC
references, and the notes on what is drawn and why."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from benchmark.experiment import BOUND_CONTROLLER
from reports.curves import candidate_flags, curve_band, has_values
from reports.data import policy_meta_frame, policy_metas
from reports.display import md_text
from reports.style import controller_palette, currency_of, ordered_controllers

# Columns a learning curve may carry with the eNMPC return on the same validation days (written by training).
REFERENCE_RETURN_COLUMNS = ("enmpc_return", "reference_return")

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


def curve_score(curves: pd.DataFrame) -> tuple[str, str, str | None]:
    """(column, axis label, note) of the learning curves' main panel; the note says why it is not capture."""
    column, label = next(((c, lab) for c, lab in CURVE_SCORES if has_values(curves, c)), CURVE_SCORES[-1])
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
        if has_values(curves, column):
            return column, label
    return None


def enmpc_cost_on(table: pd.DataFrame, scenarios: Sequence[str]) -> float | None:
    """eNMPC's mean daily cost on exactly these scenarios, if the run has an ok eNMPC cell on each of them."""
    ok = table[(table["controller"] == BOUND_CONTROLLER) & (table["status"] == "ok")]
    costs = ok.groupby("scenario")["cost"].mean()
    if not scenarios or any(s not in costs.index for s in scenarios):
        return None
    return float(costs.loc[list(scenarios)].mean())


def validation_days(policies: pd.DataFrame, controller: str) -> list[str]:
    """The validation days training evaluated on (policy meta), if every seed of the agent used the same."""
    days = {tuple(str(d) for d in meta["validation_days"]) for (agent, _), meta in policy_metas(policies).items()
            if agent == controller and isinstance(meta.get("validation_days"), list)}
    return list(days.pop()) if len(days) == 1 else []


def _shipped_checkpoints(policies: pd.DataFrame | None) -> dict[tuple[str, int], float]:
    """(controller, seed) -> timesteps of the checkpoint the store ships (policy meta ``best_timesteps``)."""
    if policies is None or policies.empty:
        return {}
    meta = policy_meta_frame(policies)
    if "best_timesteps" not in meta:
        return {}
    meta = meta.dropna(subset=["best_timesteps"])
    rows = zip(meta["controller"], meta["seed"], meta["best_timesteps"], strict=True)
    return {(str(controller), int(seed)): float(steps) for controller, seed, steps in rows}


def _draw_curves(ax: plt.Axes, data: pd.DataFrame, column: str, colour: object) -> None:
    """Thin per-seed lines (open circles: evaluations before learning_starts), thick IQM with its band."""
    for _, seed_curve in data.groupby("seed"):
        ax.plot(seed_curve["timesteps"], seed_curve[column], color=colour, alpha=0.35, lw=0.9)
        flags = candidate_flags(seed_curve)
        if flags is not None and not flags.all():
            early = seed_curve[~flags]
            ax.plot(early["timesteps"], early[column], "o", mfc="white", mec=colour, ms=4, alpha=0.8)
    band = curve_band(data, column)
    ax.plot(band["timesteps"], band["iqm"], color=colour, lw=2.2)
    ax.fill_between(band["timesteps"], band["low"], band["high"], color=colour, alpha=0.25, lw=0)


def _shade_not_candidate(ax: plt.Axes, data: pd.DataFrame) -> bool:
    """Shade the steps up to the last evaluation that is no checkpoint candidate; True if there is one."""
    flags = candidate_flags(data)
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
    elif has_values(curves, "eval_cost"):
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
    if not has_values(data, column):  # a mixed run: this agent's curves come from an older version
        ax.text(0.5, 0.5, f"no {column} recorded", transform=ax.transAxes, ha="center", va="center", color="0.4")
        ax.set_xlim(float(data["timesteps"].min()), float(data["timesteps"].max()) or 1.0)
    if main:
        if not has_values(data, column):
            notes.append(f"{md_text(agent)}: its curves record no `{column}` (trained by an older version): no lines.")
        n_seeds = data["seed"].nunique()
        notes.append(
            f"{md_text(agent)}: stars mark the shipped checkpoint of {marked} of {n_seeds} seed(s) (policy meta "
            "`best_timesteps`)." if marked else
            f"{md_text(agent)}: no policy meta with `best_timesteps`, so the shipped checkpoints are not marked."
        )
        if early:
            notes.append(f"{md_text(agent)}: the grey span and open circles are evaluations before `learning_starts` "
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
