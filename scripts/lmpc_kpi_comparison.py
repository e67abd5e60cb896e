"""KPIs of the LMPC-executed controllers (lmpc, sbm, rule_lmpc) on the 16 default days, and their comparison.

Two checkouts of the suite are compared by running this script from each (the checkout's packages are imported
from the working directory):

    cd <checkout> && ASU_BENCH_CACHE=/tmp/kpi-cache-<name> python scripts/lmpc_kpi_comparison.py play out.json
    python scripts/lmpc_kpi_comparison.py compare before.json after.json

``play`` runs each cell as the runner does (in a worker set up by `benchmark.executors.worker_init`: one BLAS
thread; the registered controller with default options, `run_episode`, `score_episode`). ``compare`` prints,
per KPI, the largest relative change over the cells, |after − before| / max(|before|, floor), with the floor of
``ABSOLUTE_FLOOR`` so that KPIs near zero (violation times, terminal deviations) are not divided by zero, and the
largest absolute change, per controller and over all cells; wall-clock KPIs (``TIMING_KPIS``) are left out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.getcwd())  # the checkout the script is run from, not the one it lives in

CONTROLLERS = ("lmpc", "sbm", "rule_lmpc")
ABSOLUTE_FLOOR = 1e-9
# Wall-clock KPIs: they measure the machine, not the controller, and are reported apart.
TIMING_KPIS = ("solve_max_s", "solve_p50_s", "solve_p95_s")


def play_cell(controller: str, index: int) -> tuple[str, str, dict[str, float], str]:
    from benchmark.controller import ControllerConfig, make_controller
    from benchmark.episode import run_episode, score_episode
    from benchmark.plant import PlantParameters
    from benchmark.scenarios import get_set

    params = PlantParameters()
    scenario = get_set("default")[index]
    result = run_episode(make_controller(ControllerConfig(controller, params, {})), scenario, params)
    kpis = score_episode(result.trajectory, scenario, params) if result.status == "ok" else {}
    return controller, scenario.name, {k: float(v) for k, v in kpis.items()}, result.status


def play(out: str, jobs: int) -> None:
    import baselines
    from benchmark.scenarios import get_set

    print(f"playing with {baselines.__file__}", flush=True)
    cells = [(c, i) for c in CONTROLLERS for i in range(len(get_set("default")))]
    started = time.perf_counter()
    results: dict[str, dict] = {}
    from benchmark.executors import worker_init

    with ProcessPoolExecutor(jobs, initializer=worker_init) as pool:
        for controller, day, kpis, status in pool.map(play_cell, *zip(*cells, strict=True)):
            results[f"{controller}|{day}"] = {"status": status, "kpis": kpis}
            print(f"{controller:10s} {day:30s} {status} cost={kpis.get('cost', math.nan):.6g}", flush=True)
    with open(out, "w") as f:
        json.dump(results, f, indent=1, sort_keys=True)
    print(f"{len(cells)} cells in {time.perf_counter() - started:.0f} s -> {out}")


def compare(before_path: str, after_path: str) -> None:
    with open(before_path) as f:
        before = json.load(f)
    with open(after_path) as f:
        after = json.load(f)
    if before.keys() != after.keys():
        raise SystemExit(f"the two files hold different cells: {sorted(before.keys() ^ after.keys())}")
    bad = [k for k in before if before[k]["status"] != after[k]["status"]]
    if bad:
        raise SystemExit(f"episode status differs in {bad}")
    for controller in (*CONTROLLERS, "all"):
        cells = [k for k in before if controller == "all" or k.startswith(f"{controller}|")]
        print(f"\n{controller}: {len(cells)} cells")
        print(f"{'KPI':28s} {'max rel. change':>15s} {'max abs. change':>15s}  {'cell (largest rel.)':36s} "
              f"{'before':>12s} {'after':>12s}")
        for name, (rel, absolute, cell, vb, va) in sorted(largest_changes(before, after, cells).items()):
            print(f"{name:28s} {rel:15.3e} {absolute:15.3e}  {cell:36s} {vb:12.6g} {va:12.6g}")


def largest_changes(before: dict, after: dict, cells: list[str]) -> dict[str, tuple[float, float, str, float, float]]:
    worst: dict[str, tuple[float, float, str, float, float]] = {}
    for cell in cells:
        a = after[cell]["kpis"]
        for name, vb in before[cell]["kpis"].items():
            va = a[name]
            if name in TIMING_KPIS or (math.isnan(vb) and math.isnan(va)):
                continue
            rel = abs(va - vb) / max(abs(vb), ABSOLUTE_FLOOR)
            absolute = max(abs(va - vb), worst.get(name, (0.0, 0.0))[1])
            if name not in worst or rel >= worst[name][0]:
                worst[name] = (rel, absolute, cell, vb, va)
            else:
                worst[name] = (*worst[name][:1], absolute, *worst[name][2:])
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("play")
    p.add_argument("out")
    p.add_argument("--jobs", type=int, default=1)
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    args = parser.parse_args()
    if args.command == "play":
        play(args.out, args.jobs)
    else:
        compare(args.before, args.after)


if __name__ == "__main__":
    main()
