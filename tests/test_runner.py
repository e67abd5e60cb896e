"""The closed loop, the scorer, the store and the runner: fairness and bookkeeping."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from registering import controllers_registered

from benchmark.cells import Cell, execute_cell
from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL, path_constraint
from benchmark.controller import ControllerConfig
from benchmark.episode import STEPS_PER_DAY, initial_state, run_episode, score_episode
from benchmark.experiment import ControllerSpec, Experiment, parse_experiment
from benchmark.metrics import KPI_COLUMNS
from benchmark.plan import plan_run
from benchmark.plant import PlantParameters, Stepper
from benchmark.runner import run_experiment
from benchmark.scenarios import get_set
from benchmark.store import Store
from benchmark.tables import export_run, kpi_table

ROOT = Path(__file__).resolve().parent.parent
TIMING_KPIS = {"solve_p50_s", "solve_p95_s", "solve_max_s"}  # wall-clock: never bit-identical



@pytest.fixture(scope="module", autouse=True)
def _fixture_controllers():
    with controllers_registered(overproducer=("fixture_controllers:OverProducer", True),
                                raiser="fixture_controllers:Raiser", nan="fixture_controllers:NanController"):
        yield


@pytest.fixture(scope="module")
def params() -> PlantParameters:
    return PlantParameters()


@pytest.fixture(scope="module")
def days():
    return get_set("epex3")


def _cell(name, scenario, params, tmp_path, **options):
    from benchmark.controller import controller_target

    return Cell(name, options, scenario, 0, params, str(tmp_path / "s.db"), None, target=controller_target(name))


def test_steady_state_saves_exactly_nothing_and_violates_nothing(params, days, tmp_path):
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (ControllerSpec("steady_state"),), scenarios=("epex3",), bound=None)
    summary = run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    assert summary.finished == len(days) == 3
    table = kpi_table(store, "t")
    assert (table["savings_pct"] == 0.0).all()
    for c in PATH_CONSTRAINTS:
        assert (table[f"viol_{c.name}_integral"] == 0.0).all()
        assert (table[f"viol_{c.name}_time_s"] == 0.0).all()
    assert np.allclose(table["terminal_dev_mol"], 0.0, atol=1e-3)


def test_overproduction_fills_the_tank_by_the_integrated_surplus(params, days, tmp_path):
    from fixture_controllers import OVERPRODUCING_INPUTS, OverProducer

    scenario = days[0]
    result = run_episode(OverProducer(ControllerConfig("overproducer", params)), scenario, params)
    assert result.status == "ok"
    traj = result.trajectory
    surplus = (traj["product_mol_s"] - scenario.demand_mol_s).to_numpy()
    assert (surplus > 1.0).all()
    expected = scenario.initial_tank_mol + np.cumsum(surplus * 900.0)
    assert np.allclose(traj["n_tank_mol"], expected, rtol=1e-9, atol=1e-3)

    # Cost computed independently: replay the same inputs on a fresh stepper, energy from its quadrature.
    stepper = Stepper(params)
    state, _ = initial_state(params, scenario)
    independent = 0.0
    for k in range(STEPS_PER_DAY):
        step = stepper.step(state, OVERPRODUCING_INPUTS, scenario.demand_mol_s)
        independent += scenario.prices[k] * step.integrals["e_net_j"] / 3.6e9
        state = step.state
    assert traj["step_cost"].sum() == pytest.approx(independent, rel=1e-12)


@pytest.mark.parametrize("name", ["raiser", "nan"])
def test_a_failing_controller_fails_only_its_cell(name, params, days, tmp_path):
    record = execute_cell(_cell(name, days[0], params, tmp_path))
    assert record.status == "failed"
    assert "step" in record.error
    assert ("blew up" in record.error) if name == "raiser" else ("invalid plant inputs" in record.error)
    if name == "raiser":
        assert len(record.trajectory) == 3  # the rows before the failure are kept


def test_unknown_controller_lists_valid_names():
    with pytest.raises(ValueError, match=r"valid names: .*steady_state"):
        Experiment("t", (ControllerSpec("no_such_thing"),))


def test_same_cell_twice_gives_identical_kpis(params, days, tmp_path):
    cell = _cell("overproducer", days[1], params, tmp_path)
    a, b = execute_cell(cell), execute_cell(cell)
    assert a.cell_hash == b.cell_hash
    np.testing.assert_equal(
        {k: v for k, v in a.kpis.items() if k not in TIMING_KPIS},
        {k: v for k, v in b.kpis.items() if k not in TIMING_KPIS},
    )
    pd.testing.assert_frame_equal(a.trajectory.drop(columns=["solve_time_s"]),
                                  b.trajectory.drop(columns=["solve_time_s"]))


def test_rerun_with_same_id_skips_finished_cells(params, tmp_path):
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (ControllerSpec("overproducer"),), scenarios=("epex3",), bound=None, seeds=(0,))
    first = run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    assert first.computed == 3
    again = run_experiment(experiment.with_overrides(seeds=[0, 1]), store, "t", executor_spec="inline", progress=False)
    assert (again.total, again.finished, again.computed) == (6, 6, 3)


def test_a_play_cell_that_is_also_the_bound_is_computed_once(params, days, tmp_path, monkeypatch, registered):
    import benchmark.runner as runner

    played: list[str] = []
    original = runner.execute_cell

    def counting(cell):
        played.append(cell.controller)
        return original(cell)

    monkeypatch.setattr(runner, "execute_cell", counting)
    # An unseeded controller as both play and bound controller (as eNMPC is), on one day: cheap to play.
    registered("shifter", "fixture_controllers:OverProducer")
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (ControllerSpec("shifter"),), scenarios=(days[0].name,),
                            bound=ControllerSpec("shifter"))
    summary = run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    assert summary.finished == 1 and summary.computed == 1
    assert played.count("shifter") == 1  # the bound's cell is the play cell
    assert played.count("steady_state") == 2  # the day's reference and nominal cells, once each


def test_a_recomputed_cell_replaces_the_old_one_in_its_run(params, days, tmp_path):
    store = Store(tmp_path / "s.db")
    store.ensure_run("t", {})
    record = execute_cell(_cell("overproducer", days[0], params, tmp_path))
    store.write_cell(record, "t")
    newer = replace(record, cell_hash="0" * 24)  # the same cell computed by other code
    store.write_cell(newer, "t")
    assert store.cells("t")["cell_hash"].tolist() == ["0" * 24]


def test_export_has_the_contract_columns(params, tmp_path):
    store = Store(tmp_path / "s.db")
    experiment = Experiment("t", (ControllerSpec("overproducer"),), scenarios=("epex3",), bound=None)
    run_experiment(experiment, store, "t", executor_spec="inline", progress=False)
    kpis_path, traj_path, curves_path = export_run(store, "t", tmp_path / "out")
    kpis = pd.read_csv(kpis_path)
    assert list(kpis.columns[:4]) == ["controller", "scenario", "seed", "status"]
    assert list(kpis.columns[4 : 4 + len(KPI_COLUMNS)]) == list(KPI_COLUMNS)
    assert len(kpis) == 3
    assert kpis["savings_pct"].lt(0).all()  # over-producing and liquefying costs money
    traj = pd.read_csv(traj_path)
    expected = ["controller", "scenario", "seed", "step", "time_s", "price", "n_mac_mol_s", "xi_tur", "xi_top",
                "f_drain_mol_s", "xi_liq", "impurity_ppm", "dt_irc_k", "n_tank_mol", "f_tank_mol_s",
                "product_mol_s", "p_comp_w", "p_liq_w", "p_tur_w", "p_net_w", "step_cost", "solve_time_s",
                "solver_status"]
    assert set(expected) <= set(traj.columns)
    assert len(traj) == 3 * STEPS_PER_DAY
    # The two files agree: each cell's cost is the sum of its exported step costs; and the exported powers keep the
    # plant's balance P_net = P_comp + P_liq - P_tur (docs/plant.md §4.5).
    per_day = traj.groupby("scenario")["step_cost"].sum()
    np.testing.assert_allclose(kpis.set_index("scenario")["cost"].loc[per_day.index], per_day, rtol=1e-9)
    np.testing.assert_allclose(traj["p_net_w"], traj["p_comp_w"] + traj["p_liq_w"] - traj["p_tur_w"], rtol=1e-9)
    assert list(pd.read_csv(curves_path).columns[:4]) == ["controller", "seed", "timesteps", "eval_return"]


def _cells_in(db: Path) -> list[tuple[str, float]]:
    try:
        with sqlite3.connect(db, timeout=5) as con:
            return con.execute(
                "SELECT r.cell_hash, r.created_at FROM results r JOIN run_cells c ON c.cell_hash = r.cell_hash "
                "WHERE c.run_id = 'killed' ORDER BY r.created_at"
            ).fetchall()
    except sqlite3.OperationalError:
        return []


@pytest.mark.slow  # two interpreter start-ups (≈2 s each); the resume logic itself is in the in-process rerun test
def test_killed_run_resumes_without_recomputing(tmp_path):
    db = tmp_path / "s.db"
    exp = tmp_path / "exp.toml"
    # 3 days; the delay (≈0.5 s a day) leaves the poller time to kill the run between the first and the last cell.
    exp.write_text(
        'name = "killed"\nscenarios = ["epex3"]\nseeds = [0]\n'
        '[register]\nslow = "fixture_controllers:OverProducer"\n'
        "[controllers.slow]\ndelay_s = 0.005\n"
        '[bound]\ncontroller = "none"\n'
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    cmd = [sys.executable, "-m", "benchmark", "run", "--experiment", str(exp), "--controller", "slow",
           "--store", str(db), "--jobs", "1", "--run-id", "killed"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not _cells_in(db) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = _cells_in(db)
    assert 1 <= len(before) < 3, "the run should have been killed part-way"
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "run: killed"
    after = dict(_cells_in(db))
    assert len(after) == 3
    assert all(after[h] == t for h, t in before), "finished cells must not be recomputed"


def test_experiment_file_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match=r"unknown x.toml top-level option\(s\) \['controlers'\]"):
        parse_experiment({"controlers": {}}, "x.toml")
    with pytest.raises(ValueError, match="unknown forecast kind"):
        parse_experiment({"forecast": "psychic", "controllers": {"steady_state": {}}}, "x.toml")
    rl = {"controllers": {"rl_lmpc": {}}}
    with pytest.raises(ValueError, match=r"x.toml: \[training\] option steps = '10': expected int"):
        parse_experiment({**rl, "training": {"steps": "10"}}, "x.toml")
    with pytest.raises(ValueError, match=r"\[training.rl_lmpc\] key\(s\) \['bound'\] cannot be set per agent"):
        parse_experiment({**rl, "training": {"rl_lmpc": {"bound": False}}}, "x.toml")
    # A key that is not the suite's is the trainer's: its options class refuses it when the run is planned.
    typo = parse_experiment({**rl, "training": {"stepz": 5}}, "x.toml")
    with pytest.raises(ValueError, match=r"\[training\] of rl_lmpc: unknown \[training\] option\(s\) \['stepz'\]"):
        plan_run(typo, Store(tmp_path / "s.db"), "x")


def test_training_overrides_per_agent(tmp_path):
    experiment = parse_experiment({"controllers": {"rl_lmpc": {}, "direct_rl": {}},
                                   "training": {"steps": 500, "env": {"price_hours": 12},
                                                "rl_lmpc": {"env": {"price_hours": 24}, "algo": "SAC"}}}, "x.toml")
    trainings = plan_run(experiment, Store(tmp_path / "s.db"), "x").trainings
    lmpc, direct = trainings[("rl_lmpc", 0)], trainings[("direct_rl", 0)]
    assert (lmpc.spec.steps, lmpc.options.algo, lmpc.options.env) == (500, "SAC", {"price_hours": 24})
    assert (direct.spec.steps, direct.options.algo, direct.options.env) == (500, "TD3", {"price_hours": 12})


def test_terminal_target_is_the_seeds_day_of_product_and_the_scorer_measures_from_it(params, days):
    # [SEED] Table 1: the tank holds 10 to 40 mol/s-days and must end the day at 20 mol/s-days (docs/plant.md §2).
    day_s = 86_400.0
    assert 20.0 * day_s == TERMINAL_TANK_MOL
    tank = path_constraint("tank")
    assert (tank.lower, tank.upper) == (10.0 * day_s, 40.0 * day_s)
    # The tank starts where it must end (docs/plant.md §0), so a controller that holds production ends on target.
    assert params.tank_initial_mol == TERMINAL_TANK_MOL
    assert all(s.initial_tank_mol == TERMINAL_TANK_MOL for s in days)
    # The scored terminal deviation of the over-producer is its whole day's surplus, integrated by hand.
    from fixture_controllers import OverProducer

    scenario = days[0]
    traj = run_episode(OverProducer(ControllerConfig("overproducer", params)), scenario, params).trajectory
    surplus_mol = float(np.sum((traj["product_mol_s"] - scenario.demand_mol_s) * 900.0))
    kpis = score_episode(traj, scenario, params)
    assert kpis["terminal_dev_mol"] == pytest.approx(surplus_mol, rel=1e-6)
    assert kpis["terminal_dev_pct"] == pytest.approx(100.0 * surplus_mol / TERMINAL_TANK_MOL, rel=1e-6)
