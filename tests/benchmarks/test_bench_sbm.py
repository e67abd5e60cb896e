"""Timings of the SBM scheduler: one identification (bypassing the cache) and one full-day schedule solve.

Targets: identification < 30 s on 2 cores; a day's Pyomo/Ipopt schedule well under a control interval. With
the project's default ``--benchmark-disable`` each benchmark runs once as a smoke test; time them with
``-o addopts="" --benchmark-only``.
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.lmpc import LmpcOptions
from baselines.sbm import SbmOptions, identify_sbm, plan_schedule
from benchmark.constraints import TERMINAL_TANK_MOL
from benchmark.scenarios import get_set


@pytest.fixture(scope="module")
def identified(params):
    return identify_sbm(params, LmpcOptions(), params.demand_mol_s)


def test_bench_identification(benchmark, params):
    model = benchmark.pedantic(identify_sbm, args=(params, LmpcOptions(), params.demand_mol_s), rounds=1,
                               iterations=1)
    assert model.fit["power_r2"] > 0.99


def test_bench_day_schedule(benchmark, identified):
    scenario = get_set("volatile")[0]
    prices = scenario.forecast(0, 96)
    demand = identified.demand_mol_s
    plan = benchmark.pedantic(plan_schedule, args=(identified, prices, scenario.initial_tank_mol, [demand],
                                                   [demand], SbmOptions()), rounds=5, iterations=1,
                              warmup_rounds=1)
    assert plan.ok
    assert abs(plan.tank_mol[-1] - TERMINAL_TANK_MOL) < 1.0
    assert np.ptp(plan.setpoints) > 5.0
