"""The eNMPC bound played on the default and validation days, and compared with a reference play of it.

    python scripts/compare_bound.py play OUT.csv [--set default|validation|all] [--options JSON] [--days N]
    python scripts/compare_bound.py table NEW.csv OLD.csv|STORE.db

``play`` runs every day through `benchmark.episode.run_episode` and `score_episode` with the controller's options
(default: the branch's defaults) and writes one row a day: the KPIs compared below, the day's wall and CPU time, the
solves and their reasons, the largest plan drift seen, and the process's peak resident memory so far (ru_maxrss).
``--code DIR`` plays another checkout's bound (e.g. ``git archive main | tar -x -C DIR``, options ``{}``).
``table`` prints the per-day differences NEW − OLD as a Markdown table; OLD is a ``play`` CSV or a result store,
whose bound cells (controller "enmpc", default options, perfect forecast) are read directly, read-only.
"""

from __future__ import annotations

import argparse
import itertools
import json
import resource
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPOSITORY = Path(__file__).resolve().parent.parent
KPIS = ("adjusted_cost", "cost", "terminal_dev_mol", "terminal_sump_dev_mol", "viol_impurity_time_s",
        "viol_dt_irc_time_s", "viol_tank_time_s", "viol_sump_time_s", "viol_impurity_max", "viol_dt_irc_max",
        "solver_failures", "n_solves")
VIOLATION_TIME = [k for k in KPIS if k.endswith("_time_s")]


def scenarios(which: str):
    """The days to play, the default ones first: the validation days import torch (agents), so a peak resident
    memory read after the default days is the bound's own."""
    from benchmark.scenarios import get_set

    if which in ("default", "all"):
        yield from (("default", s) for s in get_set("default"))
    if which in ("validation", "all"):
        from agents.training import validation_scenarios

        yield from (("validation", s) for s in validation_scenarios())


def play(out: Path, which: str, options: dict, limit: int | None) -> None:
    from benchmark.controller import ControllerConfig, make_controller
    from benchmark.episode import run_episode, score_episode
    from benchmark.plant import PlantParameters

    params = PlantParameters()
    rows = []
    for group, scenario in itertools.islice(scenarios(which), limit):
        controller = make_controller(ControllerConfig("enmpc", params, options))
        drifts = _record_drifts(controller)
        cpu = time.process_time()
        result = run_episode(controller, scenario, params)
        cpu = time.process_time() - cpu
        kpis = score_episode(result.trajectory, scenario, params) if result.status == "ok" else {}
        history = getattr(controller, "history", [])
        row = {"set": group, "scenario": scenario.name, "status": result.status, "error": result.error,
               "wall_time_s": result.wall_time_s, "cpu_time_s": cpu,
               "first_solve_s": history[0].solve_time_s if history else np.nan,
               "first_iterations": history[0].iterations if history else np.nan,
               "coarse_iterations": history[0].coarse_iterations if history else np.nan,
               "reasons": " ".join(getattr(h, "reason", "scheduled") for h in history),
               "max_drift": max((getattr(h, "drift", 0.0) for h in history), default=0.0),
               "max_plan_drift": max(drifts, default=np.nan),
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               "load_1min": float(Path("/proc/loadavg").read_text().split()[0]),
               **{k: kpis.get(k, np.nan) for k in KPIS}}
        rows.append(row)
        pd.DataFrame(rows).to_csv(out, index=False)  # after every day: a long run can be read while it goes
        print(f"{scenario.name}: {result.status}, adjusted {row['adjusted_cost']:.4f}, "
              f"wall {result.wall_time_s:.1f} s, cpu {cpu:.1f} s, solves {row['reasons']}, "
              f"peak RSS {row['peak_rss_mb']:.0f} MB", flush=True)


def _record_drifts(controller) -> list[float]:
    """Collects the plan drift the controller measures at every interval it replays its plan."""
    drifts: list[float] = []
    act = controller.act

    def recording(observation):
        action = act(observation)
        if "plan_drift" in action.stats:
            drifts.append(float(action.stats["plan_drift"]))
        return action

    controller.act = recording
    return drifts


def read_store(path: Path) -> pd.DataFrame:
    """The store's bound cells (controller "enmpc", perfect forecast, default options), the newest per day."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    rows = con.execute("SELECT scenario, wall_time_s, kpis, config FROM results WHERE controller = 'enmpc' "
                       "ORDER BY created_at").fetchall()
    con.close()
    bound = [(s, w, json.loads(kp)) for s, w, kp, config in rows
             if json.loads(config).get("options") == {} and json.loads(config).get("forecast") == "perfect"]
    frame = pd.DataFrame([{"scenario": s, "wall_time_s": w, **{k: kp.get(k, np.nan) for k in KPIS}}
                          for s, w, kp in bound])
    return frame.drop_duplicates("scenario", keep="last")


def table(new_path: Path, old_path: Path) -> None:
    new = pd.read_csv(new_path)
    old = read_store(old_path) if old_path.suffix == ".db" else pd.read_csv(old_path)
    m = new.merge(old, on="scenario", suffixes=("", "_old"))
    m["d_adjusted"] = m.adjusted_cost - m.adjusted_cost_old
    m["d_adjusted_rel"] = m.d_adjusted / m.adjusted_cost_old.abs().clip(lower=1.0)
    m["viol_time_s"] = m[VIOLATION_TIME].sum(axis=1)
    m["viol_time_s_old"] = m[[f"{k}_old" for k in VIOLATION_TIME]].sum(axis=1)
    print("| set | day | adjusted old | new − old | rel. | violation time old → new [s] | tank dev old → new [mol] "
          "| sump dev old → new [mol] | wall old → new [s] | solves |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in m.itertuples():
        print(f"| {r.set} | {r.scenario} | {r.adjusted_cost_old:.4f} | {r.d_adjusted:+.5f} | {r.d_adjusted_rel:+.1e} "
              f"| {r.viol_time_s_old:.0f} → {r.viol_time_s:.0f} "
              f"| {r.terminal_dev_mol_old:.0f} → {r.terminal_dev_mol:.0f} "
              f"| {r.terminal_sump_dev_mol_old:.1f} → {r.terminal_sump_dev_mol:.1f} "
              f"| {r.wall_time_s_old:.0f} → {r.wall_time_s:.1f} | {r.reasons} |")
    print(f"\n{len(m)} days; new − old adjusted cost: max {m.d_adjusted.max():+.5f}, sum {m.d_adjusted.sum():+.4f}, "
          f"days worse by more than 1e-6 relative: {int((m.d_adjusted_rel > 1e-6).sum())}; violation time "
          f"{m.viol_time_s_old.sum():.0f} → {m.viol_time_s.sum():.0f} s; wall median "
          f"{m.wall_time_s_old.median():.0f} → {m.wall_time_s.median():.1f} s, "
          f"max {m.wall_time_s_old.max():.0f} → {m.wall_time_s.max():.1f} s; "
          f"peak RSS {new.peak_rss_mb.max():.0f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("play")
    p.add_argument("out", type=Path)
    p.add_argument("--set", default="all", choices=("default", "validation", "all"))
    p.add_argument("--options", default="{}", help="eNMPC options as JSON")
    p.add_argument("--days", type=int, default=None, help="only the first N days")
    p.add_argument("--code", type=Path, default=REPOSITORY,
                   help="checkout whose packages are played (default: this script's), e.g. an export of main")
    t = sub.add_parser("table")
    t.add_argument("new", type=Path)
    t.add_argument("old", type=Path)
    args = parser.parse_args()
    if args.command == "play":
        sys.path.insert(0, str(args.code.resolve()))
        play(args.out, args.set, json.loads(args.options), args.days)
    else:
        table(args.new, args.old)


if __name__ == "__main__":
    main()
