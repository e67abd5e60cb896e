"""The seed paper's claims: convergence steps and verdicts by hand from the definitions, the report section and
the README's seed-claims block."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from stored import write_training

from benchmark.store import Store
from reports.data import ReportData
from reports.readme import END, SEED_END, SEED_HEADING, SEED_START, START, replace_block, update_readme
from reports.seed_claims import (
    DOES_NOT_HOLD,
    HOLDS,
    NEITHER_VIOLATES,
    PARTLY,
    claims_markdown,
    claims_section,
    claims_table,
    converged_at,
    convergence_steps,
)

STEPS = np.arange(0, 10_001, 500)  # the seed protocol: 10 000 steps, an evaluation every 500
SEEDS = range(5)


def _jump(at: int, low: float = 0.0, high: float = 100.0) -> np.ndarray:
    """A score that is ``low`` before step ``at`` and ``high`` from it on."""
    return np.where(at <= STEPS, high, low)


def _curves(jumps: dict[str, list[int]]) -> pd.DataFrame:
    """Capture curves jumping from 0 to 100 % at the given step, one per seed; eval_return is noise."""
    rows = [
        pd.DataFrame({"controller": agent, "seed": seed, "timesteps": STEPS, "eval_return": -1e3 * np.cos(STEPS),
                      "eval_capture_pct": _jump(at), "candidate": STEPS > 100})
        for agent, ats in jumps.items() for seed, at in zip(SEEDS, ats, strict=True)
    ]
    return pd.concat(rows, ignore_index=True)


# RL-LMPC jumps at 2 500..5 000, direct RL at 5 500..7 000: converged two evaluations later (the window's lag).
JUMPS = {"rl_lmpc": [2500, 3000, 3000, 3500, 5000], "direct_rl": [5500, 6000, 6000, 6500, 7000]}
CONVERGED = {"rl_lmpc": [3500, 4000, 4000, 4500, 6000], "direct_rl": [6500, 7000, 7000, 7500, 8000]}

KPIS = {
    "rl_lmpc": {
        "viol_dt_irc_time_s": [0.0, 900.0, 0.0, 1800.0, 0.0],  # mean 540 s = 0.15 h
        "power_price_corr": [-0.5, -0.4, -0.3, -0.6, -0.2],  # mean −0.4
        "savings_pct": [3.0, 4.0, 5.0, 2.0, 1.0],  # mean 3
        "terminal_dev_pct": [-3.0, 3.0, -2.5, 3.5, 3.0],  # mean |·| 3.0 (signed mean 0.8: |·| is what counts)
    },
    "direct_rl": {
        "viol_dt_irc_time_s": [3600.0, 7200.0, 0.0, 3600.0, 3600.0],  # mean 1.00 h
        "power_price_corr": [-0.1, 0.1, -0.2, -0.3, 0.0],  # mean −0.1
        "savings_pct": [2.0, 3.0, 4.0, 1.0, 0.0],  # mean 2: 1 pp below RL-LMPC, comparable
        "terminal_dev_pct": [-6.0, -5.0, -7.0, -4.0, -8.0],  # mean |·| 6.0
    },
}


def _table(kpis: dict[str, dict[str, list[float]]] = KPIS) -> pd.DataFrame:
    """One day, five seeds per agent, the baselines once; plus a failed direct_rl cell that must not count."""
    rows = [{"controller": c, "scenario": "epex_da/2023-07-15", "seed": 0, "status": "ok", "viol_dt_irc_time_s": 0.0,
             "power_price_corr": 0.0, "savings_pct": 0.0, "terminal_dev_pct": 0.0}
            for c in ("steady_state", "lmpc", "enmpc")]
    for agent, values in kpis.items():
        for seed in SEEDS:
            rows.append({"controller": agent, "scenario": "epex_da/2023-07-15", "seed": seed, "status": "ok",
                         **{k: v[seed] for k, v in values.items()}})
    if "direct_rl" in kpis:
        rows.append({"controller": "direct_rl", "scenario": "epex_da/2023-07-16", "seed": 0, "status": "failed",
                     "viol_dt_irc_time_s": 86_400.0, "power_price_corr": 1.0, "savings_pct": -500.0,
                     "terminal_dev_pct": 90.0})
    return pd.DataFrame(rows)


def _verdicts(claims: pd.DataFrame) -> list[str]:
    return claims["verdict"].tolist()


# --------------------------------------------------------------------------------------------- convergence


def test_converged_at_by_hand():
    # A jump to the final value at 3 000: r(3 000) = 33.3, r(3 500) = 66.7, r(4 000) = 100 = final; band 10.
    assert converged_at(STEPS, _jump(3000)) == 4000.0
    assert converged_at(STEPS, _jump(6000)) == 7000.0
    # A linear ramp 0 → 100 over 0..4 000: r(4 000) = (75 + 87.5 + 100) / 3 = 87.5 is 12.5 > 10 from the final
    # 100; r(4 500) = (87.5 + 100 + 100) / 3 = 95.8 is within, and so is every later one.
    ramp = np.minimum(STEPS / 40.0, 100.0)
    assert converged_at(STEPS, ramp) == 4500.0
    # Within the band at 2 000, but a dip to 40 at 6 000 takes r(6 000..7 000) to 80: converged only after it.
    dip = _jump(1000)
    dip[STEPS == 6000] = 40.0
    assert converged_at(STEPS, dip) == 7500.0
    # A decreasing score (a return falling to its final value) converges the same way: the band uses |·|.
    assert converged_at(STEPS, -_jump(3000)) == 4000.0
    # final = the rolling mean at the end: [0, 100, 100, 100, 160] ends at r = 120, band 12; r(3) = 100 is 20 off,
    # so only the last evaluation qualifies (it always does).
    assert converged_at([0, 1, 2, 3, 4], [0.0, 100.0, 100.0, 100.0, 160.0]) == 4.0
    # Order of the evaluations does not matter; fewer than three, or a non-finite score, have no step.
    assert converged_at(STEPS[::-1], _jump(3000)[::-1]) == 4000.0
    assert math.isnan(converged_at([0, 500], [0.0, 1.0]))
    assert math.isnan(converged_at([0, 500, 1000], [0.0, np.nan, 1.0]))
    # A flat curve (no improvement, band 0) is converged as soon as the window is full.
    assert converged_at([0, 500, 1000, 1500], [5.0, 5.0, 5.0, 5.0]) == 1000.0


def test_convergence_steps_use_capture_when_finite_else_the_return():
    curves = _curves({"rl_lmpc": JUMPS["rl_lmpc"]})
    steps = convergence_steps(curves)
    assert steps["converged_at"].tolist() == CONVERGED["rl_lmpc"]
    assert set(steps["score"]) == {"eval_capture_pct"} and set(steps["budget"]) == {10_000.0}
    # Seed 0 without a bound on one evaluation: its capture is not finite throughout, so its return is used.
    curves.loc[(curves["seed"] == 0) & (curves["timesteps"] == 500), "eval_capture_pct"] = np.nan
    curves.loc[curves["seed"] == 0, "eval_return"] = _jump(6000, low=-300.0, high=-100.0)
    steps = convergence_steps(curves).set_index("seed")
    assert steps.loc[0, "score"] == "eval_return" and steps.loc[0, "converged_at"] == 7000.0
    assert steps.loc[1, "score"] == "eval_capture_pct" and steps.loc[1, "converged_at"] == 4000.0
    # Curves of the old layout (no capture column) use the return.
    old = _curves({"direct_rl": JUMPS["direct_rl"]}).drop(columns=["eval_capture_pct"])
    old["eval_return"] = np.tile(_jump(6000), 5)
    assert set(convergence_steps(old)["score"]) == {"eval_return"}
    assert convergence_steps(pd.DataFrame()).empty


# --------------------------------------------------------------------------------------------- claims


def test_claims_by_hand_hold():
    claims = claims_table(_table(), _curves(JUMPS))
    assert claims.columns.tolist() == ["claim", "source", "measured", "verdict"] and len(claims) == 5
    assert _verdicts(claims) == [HOLDS] * 5
    assert all(s.startswith("[SEED] arXiv 2502.13714") for s in claims["source"])
    assert claims.loc[4, "source"].endswith("abstract")
    m = claims["measured"].tolist()
    assert "RL-LMPC median 4 000 steps (seeds 3 500 to 6 000, n = 5; paper ≈4 000, +0)" in m[0]
    assert "direct RL median 7 000 steps (seeds 6 500 to 8 000, n = 5; paper ≈7 000, +0)" in m[0]
    assert m[0].endswith("budget 10 000 steps; score: validation capture")
    # 540 s and 3 600 s per day on average; the failed cell's whole day of violation does not count.
    assert "RL-LMPC 0.15 h (seeds 0.00 to 0.50 h, n = 5)" in m[1] and "direct RL 1.00 h (seeds 0.00 to 2.00 h" in m[1]
    assert "RL-LMPC power–price correlation −0.40 (seeds −0.60 to −0.20, n = 5)" in m[2]
    assert "savings vs steady state 3.00 % (seeds 1.00 to 5.00 %, n = 5)" in m[2]
    assert "RL-LMPC 3.00 % (seeds 2.50 to 3.50 %" in m[3] and "direct RL 6.00 % (seeds 4.00 to 8.00 %" in m[3]
    assert "1.00 pp" in m[4] and "seed ranges overlap (comparable)" in m[4]


def test_claims_by_hand_that_do_not_hold_or_partly():
    kpis = {a: dict(v) for a, v in KPIS.items()}
    # Claim 1: RL-LMPC slower than direct RL.
    slow = claims_table(_table(), _curves({"rl_lmpc": JUMPS["direct_rl"], "direct_rl": JUMPS["rl_lmpc"]}))
    assert slow.loc[0, "verdict"] == DOES_NOT_HOLD and "paper ≈4 000, +3 000" in slow.loc[0, "measured"]
    assert "paper ≈7 000, −3 000" in slow.loc[0, "measured"]
    # Claim 2: neither violates; claim 3: direct RL's power rises with the price (mean +0.2);
    # claim 4: RL-LMPC ends within 2 % of the target, only direct RL misses.
    kpis["rl_lmpc"]["viol_dt_irc_time_s"] = [0.0] * 5
    kpis["direct_rl"]["viol_dt_irc_time_s"] = [0.0] * 5
    kpis["direct_rl"]["power_price_corr"] = [0.1, 0.2, 0.3, 0.2, 0.2]
    kpis["rl_lmpc"]["terminal_dev_pct"] = [1.0, -1.0, 1.5, 0.5, 1.0]
    claims = claims_table(_table(kpis), _curves(JUMPS))
    assert _verdicts(claims)[1:4] == [NEITHER_VIOLATES, PARTLY, PARTLY]
    # Claim 5: sample efficiency holds, constraints do not, economics comparable: partly.
    assert claims.loc[4, "verdict"] == PARTLY
    # RL-LMPC violates more than direct RL; no agent shifts load (positive savings but positive correlation);
    # both within 2 %; savings 10 pp apart with disjoint seed ranges; RL-LMPC slower: claim 5 does not hold.
    kpis["rl_lmpc"]["viol_dt_irc_time_s"] = [3600.0] * 5
    kpis["rl_lmpc"]["power_price_corr"] = [0.1] * 5
    kpis["direct_rl"]["terminal_dev_pct"] = [0.0] * 5
    kpis["rl_lmpc"]["savings_pct"] = [10.0, 11.0, 12.0, 10.0, 12.0]
    claims = claims_table(_table(kpis), _curves({"rl_lmpc": JUMPS["direct_rl"], "direct_rl": JUMPS["rl_lmpc"]}))
    assert _verdicts(claims) == [DOES_NOT_HOLD] * 5
    assert "seed ranges do not overlap (not comparable)" in claims.loc[4, "measured"]
    # Both miss, but RL-LMPC by more than direct RL: partly.
    kpis["rl_lmpc"]["terminal_dev_pct"] = [9.0] * 5
    kpis["direct_rl"]["terminal_dev_pct"] = [-3.0] * 5
    assert claims_table(_table(kpis), _curves(JUMPS)).loc[3, "verdict"] == PARTLY


def test_a_run_without_rl_lmpc_is_not_measurable():
    table = _table({"direct_rl": KPIS["direct_rl"]})
    claims = claims_table(table, _curves({"direct_rl": JUMPS["direct_rl"]}))
    assert all(v.startswith("not measurable: ") for v in claims["verdict"])
    assert claims.loc[0, "verdict"] == "not measurable: no rl_lmpc learning curve in the run"
    assert claims.loc[1, "verdict"] == "not measurable: no finished rl_lmpc cells in the run"
    assert claims.loc[4, "verdict"].startswith("not measurable: sample efficiency, constraints, economics (no ")
    assert set(claims["measured"]) == {"–"}
    # Nothing at all (an empty store's frames), or curves too short to have a step.
    empty = claims_table(pd.DataFrame(), pd.DataFrame())
    assert all(v.startswith("not measurable: ") for v in empty["verdict"])
    short = _curves(JUMPS).groupby(["controller", "seed"]).head(2)
    assert "fewer than 3" in claims_table(_table(), short).loc[0, "verdict"]
    # A KPI column the table lacks.
    no_corr = claims_table(_table().drop(columns=["power_price_corr"]), _curves(JUMPS))
    assert no_corr.loc[2, "verdict"] == "not measurable: no power_price_corr of rl_lmpc or direct_rl in the table"
    assert no_corr.loc[1, "verdict"] == HOLDS


# --------------------------------------------------------------------------------------------- outputs


def _data(name: str, table: pd.DataFrame, curves: pd.DataFrame) -> ReportData:
    return ReportData(store_path="s.db", run_id="r", manifest={"experiment": {"name": name}}, table=table,
                      trajectories=pd.DataFrame(), curves=curves, policies=pd.DataFrame())


def test_claims_section_of_seed_and_other_runs():
    items = claims_section(_data("seed", _table(), _curves(JUMPS)))
    assert len(items) == 2 and "trailing 3-evaluation mean" in items[0]
    shown = items[1].data
    assert shown.index.name == "claim" and shown["verdict"].tolist() == [HOLDS] * 5
    assert "<table" in items[1].to_html()
    for data in (
        _data("default", _table(), _curves(JUMPS)),  # another protocol
        _data("seed", _table({}), pd.DataFrame()),  # the seed's experiment, but no agent ran
        ReportData("s.db", "r", {}, pd.DataFrame(), pd.DataFrame(), pd.DataFrame(), pd.DataFrame()),
    ):
        items = claims_section(data)
        assert len(items) == 1 and isinstance(items[0], str) and "not a seed-protocol run" in items[0]
        assert "\n" not in items[0]


def test_claims_markdown_escapes_pipes():
    claims = claims_table(_table(), _curves(JUMPS))
    claims.loc[3, "measured"] = "a | b"
    lines = claims_markdown(claims).splitlines()
    assert lines[0] == "| claim | source | measured | verdict |" and lines[1] == "|---|---|---|---|"
    assert len(lines) == 7 and "a \\| b" in lines[5] and lines[2].endswith("| holds |")


def test_replace_block():
    text = f"a\n{START}\nold\n{END}\nb\n"
    assert replace_block(text, START, END, "new") == f"a\n{START}\nnew\n{END}\nb\n"
    with pytest.raises(ValueError, match=r"no .* block"):
        replace_block("a\n", START, END, "new")
    assert replace_block("a\n\n", START, END, "new", "## H") == f"a\n\n## H\n\n{START}\nnew\n{END}\n"


@pytest.fixture
def seed_store(tmp_path) -> Store:
    """A run of the seed experiment with the agents' learning curves (no cells: those claims are unmeasurable)."""
    store = Store(tmp_path / "s.db")
    store.ensure_run("seed", {"experiment": {"name": "seed"}, "git": "0123abcd"})
    for (agent, seed), curve in _curves(JUMPS).groupby(["controller", "seed"]):
        write_training(store, "seed", agent, seed, curve.drop(columns=["controller", "seed"]))
    return store


HEADLINE = f"# Title\n\n{START}\nthe default run's headline\n{END}\n\nafter\n"


def test_seed_run_rewrites_only_the_seed_claims_block(seed_store, tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(HEADLINE + f"\n{SEED_START}\nstale claims\n{SEED_END}\n\nend\n")
    update_readme(str(seed_store.path), "seed", tmp_path / "report", readme, tmp_path / "docs")
    text = readme.read_text()
    assert text.startswith(HEADLINE) and text.endswith(f"{SEED_END}\n\nend\n") and "stale claims" not in text
    assert not (tmp_path / "docs").exists()  # the headline's figure is not copied either
    block = text.split(SEED_START, 1)[1].split(SEED_END, 1)[0]
    assert "Run `seed` (0123abcd)" in block
    assert "`python -m benchmark run --experiment seed --all --run-id seed` then " \
           "`python -m benchmark report seed --readme`" in block
    assert "| claim | source | measured | verdict |" in block
    rows = [r for r in block.splitlines() if r.startswith("| 1.") or r.startswith("| 2.")]
    assert rows[0].endswith("| holds |") and "not measurable: no finished" in rows[1]
    assert text.count(SEED_START) == 1 and SEED_HEADING not in text


def test_seed_run_appends_the_section_when_the_markers_are_missing(seed_store, tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(HEADLINE)
    update_readme(str(seed_store.path), "seed", tmp_path / "report", readme, tmp_path / "docs")
    text = readme.read_text()
    assert text.startswith(HEADLINE) and text.endswith(f"{SEED_END}\n")
    assert text.index(SEED_HEADING) < text.index(SEED_START) < text.index("| claim | source")
    # Run again: the appended block is replaced, not appended twice.
    update_readme(str(seed_store.path), "seed", tmp_path / "report", readme, tmp_path / "docs")
    assert readme.read_text() == text
