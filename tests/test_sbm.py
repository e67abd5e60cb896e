"""The SBM scheduler as a specification: identification quality, schedule feasibility, real-day savings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import baselines.sbm as sbm
from baselines.lmpc import Lmpc, LmpcOptions
from baselines.sbm import (
    SbmController,
    SbmOptions,
    cache_key,
    closed_loop_experiment,
    identification,
    plan_schedule,
    sbm_model,
    schedule,
    sump_return_floor,
)
from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.controller import ControllerConfig, make_controller
from benchmark.episode import run_episode
from benchmark.plant import PlantParameters, economic_steady_state, target_calculator
from benchmark.scenarios import get_set

PARAMS = PlantParameters()
OPERATING_POINT = "nominal"
DEMAND = 18.24
TANK_LO, TANK_HI = 864_000.0, 3_456_000.0


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("sbm-cache"))


@pytest.fixture(scope="module")
def model(cache_dir):
    # The fit-quality figures below were validated at the seed's nominal operating point; at the economic point
    # (inputs on their bounds) the identified dynamics fit worse (measured: 0.28 mol/s held-out rms).
    return sbm_model(PARAMS, LmpcOptions(), DEMAND, cache_dir, OPERATING_POINT)


@pytest.fixture(scope="module")
def volatile_day():
    return get_set("volatile")[0]


def held_out_setpoints() -> np.ndarray:
    """Levels and ramps the identification experiment did not contain."""
    levels = np.repeat([19.0, 23.0, 14.0, 20.5, 12.8, 24.0, 17.5], 6)
    ramps = np.concatenate([[14.5, 12.6, 12.6, 12.6], np.arange(15.6, 24.3, 3.0), [24.2] * 3])
    return np.concatenate([levels, ramps])


def test_identification_fit_quality(model):
    fit = model.fit
    assert model.order in (1, 2)
    assert fit["lmpc_failures"] == 0
    assert fit["power_r2"] > 0.99 and fit["power_rms_w"] < 10_000.0
    assert fit["dt_irc_r2"] > 0.95
    # The liquefier's hinge is identified from data: ≈ w_liq = 20 kJ/mol of surplus product.
    assert 18_000.0 < model.power_hinge < 22_000.0
    # Unit-ish steady-state gain from setpoint to production.
    gain = sum(model.b) / (1.0 - sum(model.a))
    assert abs(gain - 1.0) < 0.02


def test_sbm_reproduces_a_held_out_closed_loop_response(model):
    setpoints = held_out_setpoints()
    data = closed_loop_experiment(PARAMS, Lmpc(PARAMS, LmpcOptions(), DEMAND, OPERATING_POINT), setpoints)
    predicted = model.simulate(setpoints, [DEMAND] * model.order, [DEMAND] * model.order)
    err = predicted - data["production"]
    assert np.sqrt(np.mean(err**2)) < 0.15, err
    assert np.abs(err).max() < 0.8, err  # the worst is the first interval of an 11 mol/s jump
    ramp_part = slice(7 * 6, None)  # moves of at most 3 mol/s, like the scheduler's
    assert np.abs(err[ramp_part]).max() < 0.15, err[ramp_part]
    # The tank integrates production: the SBM's tank error over the 4.4 h test stays below 0.12 % of its
    # target.
    assert np.abs(np.cumsum(err) * 900.0).max() < 2_000.0
    power = model.power_w(data["production"])
    assert np.sqrt(np.mean((power - data["p_net_w"]) ** 2)) < 0.03 * data["p_net_w"].mean()
    assert abs(power.sum() / data["p_net_w"].sum() - 1.0) < 0.01


def test_schedule_is_optimal_and_feasible_in_the_sbm_prediction(model, volatile_day):
    options = SbmOptions()
    prices = volatile_day.forecast(0, 96)
    plan = plan_schedule(model, prices, volatile_day.initial_tank_mol, [DEMAND], [DEMAND], options)
    assert plan.ok and plan.status == "optimal"
    lo, hi = model.production_range
    assert np.all(plan.setpoints >= lo - 1e-6) and np.all(plan.setpoints <= hi + 1e-6)
    moves = np.diff(np.concatenate([[DEMAND], plan.setpoints]))
    assert np.abs(moves).max() <= options.ramp_mol_s + 1e-6
    assert np.all(plan.tank_mol >= TANK_LO - 1.0) and np.all(plan.tank_mol <= TANK_HI + 1.0)
    assert abs(plan.tank_mol[-1] - TERMINAL_TANK_MOL) < 1.0
    # The plan is consistent with the SBM it was built on, and with its static limits.
    np.testing.assert_allclose(model.simulate(plan.setpoints, [DEMAND], [DEMAND]), plan.production, atol=1e-6)
    assert model.impurity_ppm(plan.production).max() <= 1500.0 + 1e-6
    # It is worth planning: it costs less than producing the demand all day, in the SBM's own prediction.
    flat = float(np.sum(prices * model.power_w(np.full(96, DEMAND)) * 900.0 / 3.6e9))
    assert plan.cost < flat
    # Cheap hours produce more than expensive hours.
    order = np.argsort(prices)
    assert plan.production[order[:24]].mean() > plan.production[order[-24:]].mean() + 3.0


def test_final_setpoint_floor_holds_the_last_setpoints_up(model, volatile_day):
    prices = volatile_day.forecast(0, 96)
    prices[-12:] += 500.0  # an expensive evening: unconstrained, the plan would produce little there
    free = plan_schedule(model, prices, volatile_day.initial_tank_mol, [DEMAND], [DEMAND], SbmOptions())
    floored = plan_schedule(model, prices, volatile_day.initial_tank_mol, [DEMAND], [DEMAND], SbmOptions(),
                            final_setpoint_floor=(8, 17.5))
    assert free.ok and floored.ok
    assert free.setpoints[-8:].min() < 17.0
    assert floored.setpoints[-8:].min() >= 17.5 - 1e-6
    assert floored.setpoints[:-8].min() < 17.5  # only the last eight are bounded
    assert floored.cost > free.cost


def test_sump_return_floor_is_the_lowest_setpoint_that_returns_the_sump():
    calculator = target_calculator(PARAMS)
    start = calculator.reference.sump_holdup_mol
    dt_floor = 2.15
    floor = sump_return_floor(calculator, start, 250.0, dt_floor, 12.42)
    assert floor is not None and 12.42 < floor < DEMAND
    for q in np.arange(floor, DEMAND, 0.1):
        target = calculator.outputs(float(q))
        assert abs(target["sump_holdup_mol"] - start) <= 250.0 and target["dt_irc_k"] >= dt_floor
    below = calculator.outputs(floor - calculator.GRID_MOL_S)
    assert abs(below["sump_holdup_mol"] - start) > 250.0 or below["dt_irc_k"] < dt_floor
    # A start the demand's own target cannot reach gives no floor.
    assert sump_return_floor(calculator, start - 5000.0, 250.0, dt_floor, 12.42) is None


@pytest.mark.slow  # two full-day episodes (≈20 s)
def test_closed_loop_saves_money_on_a_volatile_day(cache_dir, volatile_day):
    costs, trajectories = {}, {}
    for name, options in (("steady_state", {}), ("sbm", {"cache_dir": cache_dir})):
        controller = make_controller(ControllerConfig(name=name, params=PARAMS, options=options))
        result = run_episode(controller, volatile_day, PARAMS)
        assert result.status == "ok", result.error
        trajectories[name] = result.trajectory
        costs[name] = result.trajectory["step_cost"].sum()
    traj = trajectories["sbm"]
    saving = 1.0 - costs["sbm"] / costs["steady_state"]
    assert saving > 0.03, costs  # measured 8.7 % on this day
    assert abs(traj["n_tank_mol"].iloc[-1] - TERMINAL_TANK_MOL) < 0.01 * TERMINAL_TANK_MOL
    # The sump, spent at low production, is back at its day-start holdup (the economic reference's) at the end.
    start_sump = economic_steady_state(PARAMS).sump_holdup_mol
    assert abs(traj["sump_holdup_mol"].iloc[-1] - start_sump) < SbmOptions().terminal_sump_tol_mol
    assert traj["sump_holdup_mol"].min() < start_sump - 1000.0  # it was spent during the day
    for c in PATH_CONSTRAINTS:
        assert c.violation(traj[c.output]).max() == 0.0, c.name
    assert not traj["solver_failed"].any()
    assert traj["product_mol_s"].max() > DEMAND + 3.0 and traj["product_mol_s"].min() < DEMAND - 3.0


def test_identification_is_cached_in_process_and_on_disk(cache_dir, model, monkeypatch):
    path = sbm.cache_directory(cache_dir) / f"sbm-{cache_key(PARAMS, LmpcOptions(), DEMAND, OPERATING_POINT)}.json"
    assert path.is_file()
    assert sbm_model(PARAMS, LmpcOptions(), DEMAND, cache_dir, OPERATING_POINT) is model
    stored = sbm.SbmModel.from_dict(json.loads(path.read_text()))
    assert stored == model

    def no_identification(*args, **kwargs):
        raise AssertionError("identification must come from the disk cache")

    monkeypatch.setattr(identification, "identify_sbm", no_identification)
    sbm_model.cache_clear()
    assert sbm_model(PARAMS, LmpcOptions(), DEMAND, cache_dir, OPERATING_POINT) == model
    # A different LMPC tuning or operating point is a different closed loop: a different key.
    assert cache_key(PARAMS, LmpcOptions(w_product=50.0), DEMAND) != cache_key(PARAMS, LmpcOptions(), DEMAND)
    assert cache_key(PARAMS, LmpcOptions(), DEMAND, "nominal") != cache_key(PARAMS, LmpcOptions(), DEMAND)


def test_cache_location_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(sbm.CACHE_ENV, str(tmp_path))
    assert sbm.cache_directory() == tmp_path
    assert sbm.cache_directory("/somewhere/else") == Path("/somewhere/else")


def test_cache_follows_the_result_store_when_nothing_else_says(monkeypatch, tmp_path):
    monkeypatch.delenv(sbm.CACHE_ENV, raising=False)
    store = tmp_path / "elsewhere" / "results.db"
    assert sbm.cache_directory("", str(store)) == (tmp_path / "elsewhere" / "cache").resolve()
    controller = SbmController(ControllerConfig("sbm", PARAMS, {}, store_path=str(store)))
    assert controller._cache_dir == str((tmp_path / "elsewhere" / "cache").resolve())
    assert sbm.cache_directory() == sbm.PROJECT_ROOT / "results" / "cache"


def test_failed_plan_is_counted_and_the_previous_plan_kept(cache_dir, volatile_day, monkeypatch):
    calls = {"n": 0}
    real_plan = schedule.plan_schedule

    def second_plan_fails(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] >= 2:
            return schedule._failed_schedule(kwargs.get("start_step", 0), "ipopt maxIterations", 0.0)
        return real_plan(*args, **kwargs)

    monkeypatch.setattr(schedule, "plan_schedule", second_plan_fails)
    controller = SbmController(ControllerConfig(name="sbm", params=PARAMS, options={"cache_dir": cache_dir}))
    result = run_episode(controller, volatile_day, PARAMS, steps=9)
    traj = result.trajectory
    assert result.status == "ok"
    assert list(traj["solver_failed"]) == [False, False, False, False, True, False, False, False, True]
    assert "schedule: ipopt maxIterations" in traj["solver_status"].iloc[4]
    first_plan = controller.plans[0]
    assert len(controller.plans) == 1
    # The first plan's setpoints stay in force after the failed re-plans.
    assert traj["product_mol_s"].iloc[8] == pytest.approx(first_plan.setpoint_at(8), abs=0.2)


def test_real_ipopt_failure_falls_back_to_demand(cache_dir, volatile_day):
    options = {"cache_dir": cache_dir, "ipopt_max_iter": 1}
    controller = make_controller(ControllerConfig(name="sbm", params=PARAMS, options=options))
    result = run_episode(controller, volatile_day, PARAMS, steps=3)
    traj = result.trajectory
    assert result.status == "ok" and traj["solver_failed"].all()
    np.testing.assert_allclose(traj["product_mol_s"], DEMAND, atol=1e-3)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"replan_evry": 2}, "valid options"),
        ({"replan_every": 0}, "replan_every"),
        ({"ramp_mol_s": -1.0}, "ramp_mol_s"),
        ({"terminal_sump_steps": -1}, "terminal_sump_steps"),
        ({"terminal_sump_steps": 2.5}, "terminal_sump_steps"),
        ({"terminal_sump_tol_mol": 0.0}, "terminal_sump_tol_mol"),
        ({"lmpc": {"horizn": 3}}, "valid options"),
    ],
)
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        SbmOptions.from_mapping(options)
