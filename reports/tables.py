"""The report's tables, frames in and frames out: KPIs across the run's days (`kpi_summary`, `savings_pivot`,
`suspicious_days`), decision times and training cost (`decision_times`, `training_costs`), and the sample
efficiency of the RL agents, per seed and as IQM across seeds."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.metrics import BOUND_TOLERANCE, aggregate
from reports.curves import candidate_flags, has_values, iqm_with_ci
from reports.data import policy_meta_frame, policy_metas
from reports.style import fixed, ordered_controllers


def _ci_text(value: float, low: float, high: float, digits: int) -> str:
    if not math.isfinite(value):
        return "–"
    if not (math.isfinite(low) and math.isfinite(high)):
        return fixed(value, digits)
    return f"{fixed(value, digits)} [{fixed(low, digits)}, {fixed(high, digits)}]"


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
    """Days on which a cell beat the run's bound (perfect information, optimising the score): who, by how much.

    A cell beats the bound when its adjusted cost is below the day's bound cost by more than the tolerance of
    `benchmark.metrics.derive_relative_kpis` (which flags the day ``suspicious``); the bound's own cell equals it.
    """
    ok = table[(table["status"] == "ok") & table["suspicious"].astype(bool)]
    bound = ok["bound_cost"].astype(float)
    tolerance = BOUND_TOLERANCE * np.maximum(1.0, bound.abs())
    beaters = ok[ok["adjusted_cost"] < bound - tolerance]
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


# What a decision of an RL agent is; a profile's variants are named after their agent (`rl_lmpc_rank`, …).
AGENT_DECISIONS = (("rl_lmpc", "policy inference + tracking LMPC"),
                   ("direct_rl", "policy inference (+ steady-state map look-up on a setpoint action)"))


def decision_kind(controller: str) -> str:
    for agent, kind in AGENT_DECISIONS:
        if controller == agent or controller.startswith(f"{agent}_"):
            return kind
    return "optimisation / rule"


def decision_times(trajectories: pd.DataFrame) -> pd.DataFrame:
    """Per controller: the per-decision wall time of act() (for RL agents: policy inference, plus the tracking
    LMPC for rl_lmpc), in ms; ``solves`` counts the decisions that solved something (the others looked a stored
    plan up), and the median over those is given apart."""
    if trajectories.empty:
        return pd.DataFrame()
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
                "kind": decision_kind(controller),
            }
        )
    return pd.DataFrame(rows).set_index("controller")


def training_costs(policies: pd.DataFrame, curves: pd.DataFrame) -> pd.DataFrame:
    """Training cost of each RL agent and seed: the policy meta's record, else the curve's last wall time."""
    meta = policy_meta_frame(policies) if not policies.empty else pd.DataFrame(columns=["controller", "seed"])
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
    flags = candidate_flags(curve)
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
    """Per RL agent and seed: steps to 50 % and 80 % validation capture (`agents.sample_efficiency`: the first
    evaluation whose 3-evaluation rolling mean reaches the level; never → the step budget, flagged
    censored), the budget, and the best and final validation capture.

    Empty when the curves record no capture (an older store); seeds trained without the bound (capture all NaN)
    are left out, since every level would look censored for a reason that is not the agent's."""
    if curves.empty or not has_values(curves, "eval_capture_pct"):
        return pd.DataFrame()
    from agents.sample_efficiency import sample_efficiency

    meta = policy_metas(policies)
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


def steps_levels(seeds: pd.DataFrame) -> list[str]:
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
        for level in steps_levels(seeds):
            row[f"steps to {level} % IQM [95 % CI]"] = _ci_text(*iqm_with_ci(group[f"steps_to_{level}"]), 0)
            row[f"censored at {level} %"] = int(group[f"steps_to_{level}_censored"].astype(bool).sum())
        row["best validation capture IQM [%]"] = _ci_text(*iqm_with_ci(group["best_capture_pct"]), 1)
        row["final validation capture IQM [%]"] = _ci_text(*iqm_with_ci(group["final_capture_pct"]), 1)
        rows.append(row)
    return pd.DataFrame(rows).set_index("controller")
