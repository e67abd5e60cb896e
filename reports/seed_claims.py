"""The seed paper's claims, checked against a run of its own protocol (`benchmark/experiments/seed.toml`).

[SEED] is Bloor, del Rio Chanona, Tsay, "Hierarchical RL-MPC for Demand Response Scheduling", arXiv 2502.13714
(the source tag of `benchmark/plant/parameters.py`). Its claims, one row each of `claims_table`:

1. RL-LMPC converges in ≈ 4 000 training steps, direct RL in ≈ 7 000 (of 10 000) [SEED].
2. RL-LMPC violates the ΔT_IRC constraint less than direct RL [SEED].
3. Both agents load-shift: they move production away from high prices [SEED].
4. Both miss the terminal tank target, direct RL by more [SEED].
5. RL-LMPC has better sample efficiency and constraint satisfaction at economics comparable to direct RL
   [SEED, abstract].

How each is measured (a seed is one training seed of an agent; a cell's KPIs are those of `benchmark.metrics`; only
finished (``status == "ok"``) cells count, and a seed's value is its mean over the run's days, one day in the seed
protocol):

- **Converged at** (claim 1), per seed of a learning curve. Let s_0, …, s_{n−1} be the seed's validation scores at
  its evaluations t_0 < … < t_{n−1} (t_0 is the untrained policy, step 0): ``eval_capture_pct`` when that column is
  there and finite at every evaluation of the seed, else ``eval_return``. Let r_i = (s_{i−2} + s_{i−1} + s_i) / 3
  for i ≥ 2 be the trailing 3-evaluation rolling mean (the convention of `agents.sample_efficiency.steps_to_fraction`),
  initial = s_0 and final = r_{n−1} (the rolling mean at the end of training). The seed converged at t_k for the
  smallest k ≥ 2 such that |r_j − final| ≤ 0.1 · |final − initial| for every j ≥ k: from t_k on, the smoothed
  curve stays within 10 % of the seed's total improvement of where it ends. k = n − 1 always qualifies, so every
  seed with at least 3 evaluations has a step (fewer: undefined); a curve that jumps to its final value at T is
  reported at T + 2 evaluations (the window's lag), a linear ramp ending at T at about T + 1 evaluation. Per
  agent: the median and range across seeds. Holds if RL-LMPC's median is smaller than direct RL's; the measured
  text sets both against the paper's 4 000 and 7 000.
- **ΔT_IRC violation** (claim 2): ``viol_dt_irc_time_s`` / 3600, hours per day beyond the bound (plus 0.1 % of
  its range), mean across seeds. Holds if RL-LMPC's is smaller; "does not hold: neither violates" if both are 0.
- **Load shifting** (claim 3): an agent load-shifts when its mean across seeds of ``power_price_corr`` (Pearson
  correlation of net power with price) is < 0 and its mean ``savings_pct`` against the run's steady-state
  reference is > 0. Holds if both agents do, partly if one does, does not hold if neither.
- **Terminal miss** (claim 4): an agent misses when its mean across seeds of |``terminal_dev_pct``| (end-of-day
  tank deviation from the target, % of the target) is > 2 %. Holds if both miss and direct RL's deviation is the
  larger, partly if at least one misses otherwise, does not hold if neither misses.
- **Claim 5** combines sample efficiency (claim 1 holds), constraint satisfaction (claim 2 holds) and comparable
  economics: |mean savings_pct of RL-LMPC − that of direct RL| ≤ 1 percentage point, or the two agents' per-seed
  ranges [min, max] of savings_pct overlap. Holds if all three do, does not hold if none does, partly otherwise;
  not measurable when any of the three is not.

A claim whose cells or curves the run lacks gets "not measurable: <why>". `claims_table` is pure (frames in, a
frame out); `claims_section` is the report's section and `claims_markdown` the README's table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from reports.data import ReportData, experiment_name
from reports.display import Item, md_code
from reports.style import styled

SEED_EXPERIMENT = "seed"
AGENTS = ("rl_lmpc", "direct_rl")
LABELS = {"rl_lmpc": "RL-LMPC", "direct_rl": "direct RL"}
PAPER_CONVERGENCE_STEPS = {"rl_lmpc": 4000, "direct_rl": 7000}
ROLLING_EVALUATIONS = 3
CONVERGENCE_BAND = 0.1  # share of |final − initial| the smoothed curve must stay within
TERMINAL_MISS_PCT = 2.0
COMPARABLE_SAVINGS_PP = 1.0
SCORE_LABELS = {"eval_capture_pct": "validation capture", "eval_return": "validation return"}

HOLDS, DOES_NOT_HOLD, PARTLY = "holds", "does not hold", "partly"
NEITHER_VIOLATES = "does not hold: neither violates"
COLUMNS = ("claim", "source", "measured", "verdict")
SEED_SOURCE = "[SEED] arXiv 2502.13714"
CLAIMS = (
    ("1. RL-LMPC converges in ≈4 000 training steps, direct RL in ≈7 000 (of 10 000)", SEED_SOURCE),
    ("2. RL-LMPC violates the ΔT_IRC constraint less than direct RL", SEED_SOURCE),
    ("3. Both agents load-shift (shift production away from high prices)", SEED_SOURCE),
    ("4. Both miss the terminal tank target, direct RL by more", SEED_SOURCE),
    (
        "5. RL-LMPC: better sample efficiency and constraint satisfaction, economics comparable to direct RL",
        "[SEED] arXiv 2502.13714, abstract",
    ),
)


def not_measurable(why: str) -> str:
    return f"not measurable: {why}"


def is_measurable(verdict: str) -> bool:
    return not verdict.startswith("not measurable")


# --------------------------------------------------------------------------------------------- convergence


def converged_at(timesteps: Sequence[float], scores: Sequence[float], window: int = ROLLING_EVALUATIONS,
                 band: float = CONVERGENCE_BAND) -> float:
    """The step at which one seed converged (module docstring); NaN with fewer than ``window`` evaluations.

    ``timesteps`` and ``scores`` are the seed's evaluations in any order (sorted by step here)."""
    t = np.asarray(timesteps, dtype=float)
    s = np.asarray(scores, dtype=float)
    if t.shape != s.shape:
        raise ValueError(f"timesteps and scores must have equal length, got {t.shape}, {s.shape}")
    if t.size < window or not np.all(np.isfinite(s)):
        return math.nan
    order = np.argsort(t, kind="stable")
    t, s = t[order], s[order]
    rolling = pd.Series(s).rolling(window, min_periods=window).mean().to_numpy()
    final, initial = rolling[-1], s[0]
    within = np.abs(rolling - final) <= band * abs(final - initial)
    within[: window - 1] = False  # no full window yet
    # The first index from which every later one is within: one past the last one outside.
    outside = np.flatnonzero(~within)
    return float(t[outside[-1] + 1])


def seed_score(curve: pd.DataFrame) -> str:
    """The score column of one seed's curve: eval_capture_pct if present and finite throughout, else eval_return."""
    if "eval_capture_pct" in curve:
        capture = pd.to_numeric(curve["eval_capture_pct"], errors="coerce").to_numpy(dtype=float)
        if capture.size and np.all(np.isfinite(capture)):
            return "eval_capture_pct"
    return "eval_return"


def convergence_steps(curves: pd.DataFrame) -> pd.DataFrame:
    """One row per (controller, seed) of the curves: converged_at, score (its column), evaluations, budget."""
    columns = ["controller", "seed", "converged_at", "score", "evaluations", "budget"]
    if not len(curves) or not {"controller", "seed", "timesteps"} <= set(curves.columns):
        return pd.DataFrame(columns=columns)
    rows = []
    for (controller, seed), curve in curves.groupby(["controller", "seed"], sort=True):
        score = seed_score(curve)
        values = (pd.to_numeric(curve[score], errors="coerce") if score in curve
                  else pd.Series(np.nan, index=curve.index))
        rows.append({
            "controller": controller,
            "seed": seed,
            "converged_at": converged_at(curve["timesteps"], values),
            "score": score,
            "evaluations": len(curve),
            "budget": float(curve["timesteps"].max()),
        })
    return pd.DataFrame(rows, columns=columns)


# --------------------------------------------------------------------------------------------- per seed


def _steps(value: float) -> str:
    return f"{value:,.0f}".replace(",", " ")


def _num(value: float, digits: int) -> str:
    text = f"{value:.{digits}f}"
    return "0" + text[2:] if text.startswith("-0") and float(text) == 0.0 else text.replace("-", "−")


def _spread(values: pd.Series, digits: int, unit: str = "") -> str:
    """'mean (seeds min–max, n seeds)' with units."""
    u = f" {unit}" if unit else ""
    return (f"{_num(values.mean(), digits)}{u} (seeds {_num(values.min(), digits)} to {_num(values.max(), digits)}"
            f"{u}, n = {len(values)})")


def _ok_cells(table: pd.DataFrame) -> pd.DataFrame:
    if not len(table) or not {"controller", "seed", "status"} <= set(table.columns):
        return pd.DataFrame(columns=["controller", "seed", "status"])
    return table[table["status"] == "ok"]


def per_seed(table: pd.DataFrame, agent: str, kpi: str, transform=None) -> pd.Series:
    """An agent's KPI per seed: the mean over its finished cells (days) of each seed, NaN cells dropped."""
    cells = _ok_cells(table)
    cells = cells[cells["controller"] == agent]
    if kpi not in cells or cells.empty:
        return pd.Series(dtype=float)
    values = pd.to_numeric(cells[kpi], errors="coerce").astype(float)
    if transform is not None:
        values = transform(values)
    return values.groupby(cells["seed"]).mean().dropna()


def _kpi_values(table: pd.DataFrame, kpi: str, transform=None) -> tuple[dict[str, pd.Series], str | None]:
    """Per agent the per-seed values of ``kpi``, or the reason it is not measurable."""
    cells = _ok_cells(table)
    missing = [a for a in AGENTS if not (cells["controller"] == a).any()]
    if missing:
        return {}, f"no finished {' or '.join(missing)} cells in the run"
    values = {a: per_seed(table, a, kpi, transform) for a in AGENTS}
    empty = [a for a in AGENTS if values[a].empty]
    if empty:
        return {}, f"no {kpi} of {' or '.join(empty)} in the table"
    return values, None


# --------------------------------------------------------------------------------------------- claims


def claim_convergence(curves: pd.DataFrame) -> tuple[str, str]:
    steps = convergence_steps(curves)
    missing = [a for a in AGENTS if not (steps["controller"] == a).any()]
    if missing:
        return "–", not_measurable(f"no {' or '.join(missing)} learning curve in the run")
    by_agent = {a: steps.loc[steps["controller"] == a, "converged_at"].dropna() for a in AGENTS}
    short = [a for a in AGENTS if by_agent[a].empty]
    if short:
        return "–", not_measurable(
            f"{' and '.join(short)} curves have fewer than {ROLLING_EVALUATIONS} (finite) evaluations")
    parts = []
    for a in AGENTS:
        v, paper = by_agent[a], PAPER_CONVERGENCE_STEPS[a]
        median = float(v.median())
        parts.append(
            f"{LABELS[a]} median {_steps(median)} steps (seeds {_steps(v.min())} to {_steps(v.max())}, "
            f"n = {len(v)}; paper ≈{_steps(paper)}, {'+' if median >= paper else '−'}{_steps(abs(median - paper))})"
        )
    rows = steps[steps["controller"].isin(AGENTS)]
    budget = _steps(rows["budget"].max())
    scores = " or ".join(SCORE_LABELS.get(c, c) for c in sorted(set(rows["score"])))
    measured = "; ".join(parts) + f"; budget {budget} steps; score: {scores}"
    medians = {a: float(by_agent[a].median()) for a in AGENTS}
    return measured, HOLDS if medians["rl_lmpc"] < medians["direct_rl"] else DOES_NOT_HOLD


def claim_dt_irc(table: pd.DataFrame) -> tuple[str, str]:
    values, why = _kpi_values(table, "viol_dt_irc_time_s")
    if why:
        return "–", not_measurable(why)
    hours = {a: values[a] / 3600.0 for a in AGENTS}
    measured = "ΔT_IRC violation per day: " + "; ".join(f"{LABELS[a]} {_spread(hours[a], 2, 'h')}" for a in AGENTS)
    means = {a: float(hours[a].mean()) for a in AGENTS}
    if means["rl_lmpc"] == 0.0 and means["direct_rl"] == 0.0:
        return measured, NEITHER_VIOLATES
    return measured, HOLDS if means["rl_lmpc"] < means["direct_rl"] else DOES_NOT_HOLD


def _economics(table: pd.DataFrame) -> tuple[dict[str, pd.Series], str | None]:
    return _kpi_values(table, "savings_pct")


def claim_load_shifting(table: pd.DataFrame) -> tuple[str, str]:
    corr, why = _kpi_values(table, "power_price_corr")
    if why:
        return "–", not_measurable(why)
    savings, why = _economics(table)
    if why:
        return "–", not_measurable(why)
    shifts = {a: corr[a].mean() < 0.0 and savings[a].mean() > 0.0 for a in AGENTS}
    measured = "; ".join(
        f"{LABELS[a]} power–price correlation {_spread(corr[a], 2)}, savings vs steady state "
        f"{_spread(savings[a], 2, '%')}" for a in AGENTS
    )
    n = sum(shifts.values())
    return measured, HOLDS if n == 2 else PARTLY if n == 1 else DOES_NOT_HOLD


def claim_terminal(table: pd.DataFrame) -> tuple[str, str]:
    values, why = _kpi_values(table, "terminal_dev_pct", transform=np.abs)
    if why:
        return "–", not_measurable(why)
    measured = "|terminal tank deviation| from the target: " + "; ".join(
        f"{LABELS[a]} {_spread(values[a], 2, '%')}" for a in AGENTS) + f"; miss = > {TERMINAL_MISS_PCT:g} %"
    means = {a: float(values[a].mean()) for a in AGENTS}
    misses = {a: means[a] > TERMINAL_MISS_PCT for a in AGENTS}
    if all(misses.values()) and means["direct_rl"] > means["rl_lmpc"]:
        return measured, HOLDS
    return measured, PARTLY if any(misses.values()) else DOES_NOT_HOLD


def comparable_economics(savings: dict[str, pd.Series]) -> tuple[bool, str]:
    """Comparable: |difference of mean savings| ≤ 1 pp, or the per-seed ranges overlap; and its text."""
    r, d = savings["rl_lmpc"], savings["direct_rl"]
    diff = float(r.mean() - d.mean())
    overlap = r.min() <= d.max() and d.min() <= r.max()
    ok = abs(diff) <= COMPARABLE_SAVINGS_PP or overlap
    return ok, (f"savings RL-LMPC − direct RL {_num(diff, 2)} pp, seed ranges "
                f"{'overlap' if overlap else 'do not overlap'} ({'comparable' if ok else 'not comparable'})")


def claim_combined(sample_efficiency: str, constraints: str, table: pd.DataFrame) -> tuple[str, str]:
    savings, why = _economics(table)
    unmeasurable = [name for name, v in (("sample efficiency", sample_efficiency), ("constraints", constraints))
                    if not is_measurable(v)]
    if why:
        unmeasurable.append(f"economics ({why})")
    if unmeasurable:
        return "–", not_measurable(f"{', '.join(unmeasurable)} not measurable")
    comparable, text = comparable_economics(savings)
    parts = (sample_efficiency == HOLDS, constraints == HOLDS, comparable)
    measured = f"sample efficiency (claim 1): {sample_efficiency}; constraints (claim 2): {constraints}; {text}"
    n = sum(parts)
    return measured, HOLDS if n == 3 else DOES_NOT_HOLD if n == 0 else PARTLY


def claims_table(table: pd.DataFrame, curves: pd.DataFrame) -> pd.DataFrame:
    """One row per claim of the seed paper: claim, source, measured (numbers with units), verdict.

    ``table`` is `benchmark.tables.kpi_table` of the run, ``curves`` its `Store.learning_curves`; the definitions
    are the module docstring's."""
    results = [claim_convergence(curves), claim_dt_irc(table), claim_load_shifting(table), claim_terminal(table)]
    results.append(claim_combined(results[0][1], results[1][1], table))
    rows = [(claim, source, measured, verdict) for (claim, source), (measured, verdict) in zip(CLAIMS, results,
                                                                                              strict=True)]
    return pd.DataFrame(rows, columns=list(COLUMNS))


# --------------------------------------------------------------------------------------------- outputs


def is_seed_experiment(manifest: dict | None) -> bool:
    """The run's experiment is the seed protocol (`benchmark/experiments/seed.toml`, named "seed")."""
    return experiment_name(manifest) == SEED_EXPERIMENT


def _has_agents(table: pd.DataFrame, curves: pd.DataFrame) -> bool:
    return any(
        "controller" in frame and frame["controller"].isin(AGENTS).any() for frame in (table, curves) if len(frame)
    )


def claims_markdown(claims: pd.DataFrame) -> str:
    """The claims as a markdown table: claim | source | measured | verdict."""
    def cell(value: object) -> str:
        return str(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(cell(row[c]) for c in COLUMNS) + " |" for _, row in claims.iterrows()]
    return "\n".join(lines)


def claims_section(data: ReportData) -> list[Item]:
    """The report's section on the seed paper's claims; one line when the run is not of the seed protocol."""
    exp = data.manifest.get("experiment") if isinstance(data.manifest, dict) else None
    name = exp.get("name", "?") if isinstance(exp, dict) else "?"
    if not is_seed_experiment(data.manifest) or not _has_agents(data.table, data.curves):
        why = (f"experiment {md_code(name)}" if not is_seed_experiment(data.manifest)
               else "no direct_rl or rl_lmpc cells or learning curves")
        return [f"This is not a seed-protocol run ({why}): the seed paper's claims are checked on runs of "
                "`benchmark/experiments/seed.toml` (`python -m benchmark run --experiment seed --all --run-id seed`)."]
    claims = claims_table(data.table, data.curves)
    return [
        "The seed paper's claims against this run of its protocol. Values are means across seeds with the per-seed "
        "range (convergence: median and range); *converged at* is the first evaluation from which the trailing "
        "3-evaluation mean of the validation score stays within 10 % of the seed's total improvement of its final "
        "value (definitions in `reports/seed_claims.py`).",
        styled(claims.set_index("claim"), "The seed paper's claims, measured").set_properties(
            **{"text-align": "left", "white-space": "normal"}),
    ]
