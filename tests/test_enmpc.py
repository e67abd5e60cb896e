"""Economic NMPC: the discretisation matches the plant, the optimum is feasible and cheap, the closed loop keeps its
promises (equals the open-loop plan on a perfect forecast, survives failed solves), and on real days it beats the
steady state. Full-day runs are marked slow."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from baselines.enmpc import (
    EnmpcController,
    EnmpcOptions,
    EnmpcProblem,
    enmpc_problem,
    radau_collocation,
)
from baselines.rule import RuleOptions, rule_setpoints
from baselines.steady_state import SteadyStateController
from benchmark.constraints import PATH_CONSTRAINTS, TERMINAL_TANK_MOL
from benchmark.controller import ControllerConfig, Observation, make_controller
from benchmark.episode import STEPS_PER_DAY, inventory_rates, run_episode, score_episode, step_cost
from benchmark.metrics import inventory_value
from benchmark.plant import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    SUMP_SHORTFALL_J_PER_MOL,
    SUMP_SURPLUS_J_PER_MOL,
    PlantParameters,
    Stepper,
    economic_steady_state,
    evaluate_outputs,
    operating_point,
    plant_functions,
    target_calculator,
)
from benchmark.scenarios import get_set

PARAMS = PlantParameters()
SHORT = 8  # intervals of the fast open-loop tests (2 h)
# Cheap-then-dear prices [currency/MWh]: the price ratio 10 exceeds the break-even of storing product (≈2.2:
# compression plus liquefaction ≈36 kJ/mol against ≈16 kJ/mol saved by producing less later).
SHIFT_PRICES = np.array([20.0] * 4 + [200.0] * 4)
HARD = EnmpcOptions(terminal="hard")  # the seed's terminal equalities, which most plan checks below are about
REL_TOL = 1e-3  # path constraints on the simulated plant, relative to the bound
SUMP = plant_functions(PARAMS).layout.sump  # state index of the sump holdup
# The sump's end on the simulated plant against its planned (= day-start) value: the collocation's prediction of the
# sump misses by ≈3 mol after the ≈2000-mol swings of a 2-h shift or a full day (measured), 0.02 % of the holdup.
SUMP_PLANT_TOL_MOL = 25.0


def _start(scenario=None):
    demand = PARAMS.demand_mol_s if scenario is None else scenario.demand_mol_s
    tank = PARAMS.tank_initial_mol if scenario is None else scenario.initial_tank_mol
    return operating_point(PARAMS, "economic", demand, tank)


def _replay(inputs, state=None):
    """Apply a plan to the real plant (IDAS stepper); returns per-interval outputs and net energies."""
    stepper = Stepper(PARAMS)
    state = _start()[0] if state is None else state
    outputs, energies = [], []
    for u in inputs:
        result = stepper.step(state, u)
        state = result.state
        outputs.append(result.outputs)
        energies.append(result.integrals["e_net_j"])
    return outputs, np.array(energies)


def _violations(outputs) -> dict[str, float]:
    """Largest violation of each path constraint, relative to the bound it crosses (a zero bound: to the other).

    ``outputs`` maps output names to arrays: a trajectory frame, or a list of per-interval output dicts.
    """
    if isinstance(outputs, list):
        outputs = {name: np.array([row[name] for row in outputs]) for name in OUTPUT_NAMES}
    worst = {}
    for c in PATH_CONSTRAINTS:
        v = np.asarray(outputs[c.output], dtype=float)
        below = np.max(c.lower - v) / (abs(c.lower) or abs(c.upper))
        above = np.max(v - c.upper) / (abs(c.upper) or abs(c.lower))
        worst[c.name] = float(max(below, above, 0.0))
    return worst


@pytest.fixture(scope="module")
def shift_solution():
    state, inputs = _start()
    return enmpc_problem(PARAMS, HARD, SHORT).solve(state.x, state.z, SHIFT_PRICES, inputs)


@pytest.fixture(scope="module")
def valued_solution():
    """The default bound's plan on the same hours: the scorer's valuation of the end-of-day inventories."""
    state, inputs = _start()
    return enmpc_problem(PARAMS, EnmpcOptions(), SHORT).solve(state.x, state.z, SHIFT_PRICES, inputs)


# ------------------------------------------------------------------------------------------------ options


def test_unknown_option_is_rejected_with_the_valid_names():
    with pytest.raises(ValueError, match=r"valid options: .*resolve_every"):
        EnmpcOptions.from_mapping({"resolve_evry": 2})


@pytest.mark.parametrize("bad", [{"terminal": "loose"}, {"degree": 0}, {"horizon": 97}, {"tol": 0.0},
                                 {"derivatives": "finite"}, {"move_weight": -1.0}, {"terminal_sump": "end"},
                                 {"replan": "hourly"}, {"drift_tol": 0.0}])
def test_invalid_option_values_are_rejected(bad):
    with pytest.raises(ValueError):
        EnmpcOptions.from_mapping(bad)


@pytest.mark.parametrize(("option", "valid"), [("terminal_sump", "'start', 'free'"), ("terminal", "'valued', 'hard'")])
def test_invalid_terminal_modes_name_the_valid_ones(option, valid):
    with pytest.raises(ValueError, match=rf"{option} must be one of \({valid}\), got 'bogus'"):
        EnmpcOptions(**{option: "bogus"})


def test_options_from_mapping_normalise_ipopt_passthrough():
    opts = EnmpcOptions.from_mapping({"ipopt_options": {"print_level": 5, "acceptable_tol": 1e-4},
                                      "resolve_every": 2.0})
    assert opts.ipopt_options == (("acceptable_tol", 1e-4), ("print_level", 5))
    assert opts.resolve_every == 2
    hash(opts)  # options key the problem cache


def test_registry_builds_the_controller():
    controller = make_controller(ControllerConfig("enmpc", PARAMS, {"horizon": 4}))
    assert isinstance(controller, EnmpcController)
    assert controller.name == "enmpc"


# ------------------------------------------------------------------------------------------ discretisation


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_radau_collocation_is_exact_on_polynomials_of_its_degree(degree):
    c, d, b = radau_collocation(degree)
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    poly = tau**degree
    np.testing.assert_allclose(c.T @ poly, degree * tau[1:] ** (degree - 1), atol=1e-12)  # derivative
    np.testing.assert_allclose(d @ poly, 1.0, atol=1e-12)  # end value
    # Radau quadrature on the d collocation points is exact up to degree 2d - 2.
    for k in range(2 * degree - 1):
        np.testing.assert_allclose(b @ tau[1:] ** k, 1.0 / (k + 1), atol=1e-12)


@pytest.mark.parametrize(("terminal", "terminal_sump"), [("hard", "start"), ("valued", "start"), ("valued", "free")])
def test_structured_derivatives_equal_casadi_automatic_ones(terminal, terminal_sump):
    options = EnmpcOptions(terminal=terminal, terminal_sump=terminal_sump)
    structured = EnmpcProblem(PARAMS, options, 2)
    automatic = EnmpcProblem(PARAMS, dataclasses.replace(options, derivatives="mx"), 2)
    assert structured.n_global == {"hard": 0, "valued": 2 if terminal_sump == "start" else 1}[terminal]
    state, inputs = _start()
    rng = np.random.default_rng(1)
    w = structured.initial_guess(state.x, state.z, inputs) * (1 + 0.01 * rng.standard_normal(structured.n_w))
    u_prev = (inputs - structured.u_lo) / (structured.u_hi - structured.u_lo)
    # Valuation coefficients with a convex tank (positive price) and a concave sump (negative price) part.
    valuation = [9.0e-4, 3.0e-4, 0.0, -2.0e-5, 0.0, -1.0e-5]
    p = np.concatenate([state.x / structured.x_scale, [30.0, -10.0], 0.9 * u_prev, [18.24, 1.7e6, 9.5e3, 20.0],
                        valuation])
    lam_g = rng.standard_normal(structured._nlp["g"].numel())
    for name, args in (("nlp_jac_g", [w, p]), ("nlp_grad_f", [w, p]), ("nlp_hess_l", [w, p, 0.7, lam_g])):
        ours = structured._solver("cold").get_function(name)(*args)
        ref = automatic._solver("cold").get_function(name)(*args)
        ours, ref = (ours, ref) if isinstance(ours, tuple) else ((ours,), (ref,))
        for a, b in zip(ours, ref, strict=True):
            a, b = ca.densify(a).full(), ca.densify(b).full()
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max()), err_msg=name)


# ------------------------------------------------------------------------------------- short open-loop solve


def test_short_horizon_converges_and_matches_the_plant(shift_solution):
    sol = shift_solution
    assert sol.status == "Solve_Succeeded" and sol.success
    lo, hi = PARAMS.bounds.as_arrays()
    assert np.all(sol.inputs >= lo) and np.all(sol.inputs <= hi)
    outputs, energies = _replay(sol.inputs)
    measured = float(SHIFT_PRICES @ energies / 3.6e9)
    assert sol.predicted_cost == pytest.approx(measured, rel=5e-3)
    # The collocation quadrature is the runner's exact interval energy to well below the 0.5 % budget (the
    # largest error, ≈2e-4, follows the big input step whose sub-minute transient one Radau element smooths).
    np.testing.assert_allclose(sol.energies_j[:, 3], energies, rtol=1e-3)
    assert all(v <= REL_TOL for v in _violations(outputs).values()), _violations(outputs)
    # Predicted outputs at the interval ends are the plant's: measured ≤ 5.7 ppm and ≤ 0.007 K right after the
    # 20 mol/s air step of this plan, far less in smooth stretches (where full days meet their bounds).
    imp, dt = (np.array([o[name] for o in outputs]) for name in ("impurity_ppm", "dt_irc_k"))
    np.testing.assert_allclose(sol.output("impurity_ppm"), imp, atol=8.0)
    np.testing.assert_allclose(sol.output("dt_irc_k"), dt, atol=0.01)
    assert outputs[-1]["n_tank_mol"] == pytest.approx(TERMINAL_TANK_MOL, rel=1e-5)


def test_finer_collocation_brings_the_prediction_closer_to_the_plant(shift_solution):
    state, inputs = _start()
    fine = enmpc_problem(PARAMS, EnmpcOptions(terminal="hard", elements_per_interval=2), SHORT).solve(
        state.x, state.z, SHIFT_PRICES, inputs)
    assert fine.success

    def mismatch(sol):
        outputs, energies = _replay(sol.inputs)
        imp = np.array([o["impurity_ppm"] for o in outputs])
        return np.abs(sol.output("impurity_ppm") - imp).max(), np.abs(sol.energies_j[:, 3] / energies - 1).max()

    coarse_imp, coarse_energy = mismatch(shift_solution)
    fine_imp, fine_energy = mismatch(fine)
    # Two elements leave ≈1.8 ppm after the plan's big air step whatever the plan (measured on four plans), so
    # the impurity gain is smaller when one element already does well: 3.3 -> 1.7 ppm on this sump-closing plan.
    assert fine_imp < 0.6 * coarse_imp
    assert fine_energy < 0.5 * coarse_energy
    assert fine.predicted_cost == pytest.approx(shift_solution.predicted_cost, rel=1e-3)


def test_cheap_then_dear_prices_shift_production_through_the_tank(shift_solution):
    tank = shift_solution.output("n_tank_mol")
    # Product is stored while power is cheap and drawn down when it is dear, ending at the target.
    assert tank[3] > TERMINAL_TANK_MOL + 1_000.0
    assert tank[-1] == pytest.approx(TERMINAL_TANK_MOL, abs=1.0)
    n_mac = shift_solution.inputs[:, 0]
    assert n_mac[:4].mean() > n_mac[4:].mean() + 2.0
    # And it costs less than holding the steady state over the same hours.
    state, inputs = _start()
    _, energies = _replay([inputs] * SHORT, state)
    assert shift_solution.predicted_cost < float(SHIFT_PRICES @ energies / 3.6e9)


@pytest.mark.parametrize("initialisation", ["coarse", "steady"])
def test_the_rule_coarse_and_steady_starts_reach_the_same_optimum(shift_solution, initialisation):
    assert shift_solution.initial_guess == "coarse" and shift_solution.coarse_iterations > 0
    state, inputs = _start()
    other = enmpc_problem(PARAMS, EnmpcOptions(terminal="hard", initialisation=initialisation), SHORT).solve(
        state.x, state.z, SHIFT_PRICES, inputs)
    assert other.success and other.initial_guess == initialisation
    assert (other.coarse_iterations == 0) == (initialisation == "steady")
    assert other.predicted_cost == pytest.approx(shift_solution.predicted_cost, rel=1e-6)
    lo, hi = PARAMS.bounds.as_arrays()
    # One optimum, left at different points of a flat direction by Ipopt's tol 1e-6 (measured on the sump-closing
    # plan: xi_top apart by 1.2e-4 of its range, costs by 1e-8; by 2e-9 at tol 1e-8).
    np.testing.assert_allclose((other.inputs - shift_solution.inputs) / (hi - lo), 0.0, atol=5e-4)


def test_the_rule_start_is_the_rules_load_shift_on_the_coarse_model():
    state, _ = _start()
    # Six hours: cheap, dear, then the two hours the rule holds at or above the demand before the day's end.
    prices = np.repeat([20.0, 200.0, 100.0], [8, 8, 8])
    coarse = enmpc_problem(PARAMS, EnmpcOptions(), prices.size)._coarse()
    start = coarse.rule_start(state.x, state.z, prices, PARAMS.demand_mol_s)
    setpoints = rule_setpoints(PARAMS, prices, PARAMS.demand_mol_s, RuleOptions())
    assert setpoints.max() > PARAMS.demand_mol_s > setpoints.min()  # the cheap and dear hours are traded
    calculator = target_calculator(PARAMS, PARAMS.demand_mol_s)
    x_start, n_coll = state.x / coarse.x_scale, coarse.m * (coarse.nx + coarse.nz)
    for k, setpoint in enumerate(setpoints):
        block = start.w[k * coarse.w_block : (k + 1) * coarse.w_block]
        u = coarse.u_lo + (coarse.u_hi - coarse.u_lo) * block[: coarse.nu]
        np.testing.assert_allclose(u, calculator.inputs(setpoint), rtol=1e-12)
        residual = np.asarray(coarse._interval(x_start, block, PARAMS.demand_mol_s)[0]).ravel()[:n_coll]
        assert np.abs(residual).max() < 1e-8  # the implicit-Euler model's own response, interval by interval
        x_start = block[coarse._x_end_offset : coarse._x_end_offset + coarse.nx]


def _plan_adjusted_cost(sol, state) -> float:
    """A plan's electricity plus the scorer's valuation of where it ends (`benchmark.metrics.inventory_value`)."""
    tank_dev = sol.output("n_tank_mol")[-1] - TERMINAL_TANK_MOL
    sump_dev = sol.states[-1, SUMP] - state.x[SUMP]
    rates = inventory_rates(PARAMS, PARAMS.demand_mol_s, TERMINAL_TANK_MOL)
    return sol.predicted_cost - inventory_value(tank_dev, sump_dev, rates, float(np.mean(sol.prices)))


@pytest.mark.parametrize("prices", [SHIFT_PRICES, SHIFT_PRICES - 60.0], ids=["positive", "negative-mean"])
def test_the_valued_terminal_is_never_worse_on_adjusted_cost_than_the_hard_one(prices):
    """The bound optimises the score: ending off target only where the valuation pays for it, so its adjusted cost
    is at most the hard-terminal plan's (which ends on both targets, its adjusted cost its electricity), in the
    convex (positive mean price) and the concave (negative mean price) valuation alike."""
    state, inputs = _start()
    hard = enmpc_problem(PARAMS, HARD, SHORT).solve(state.x, state.z, prices, inputs)
    valued = enmpc_problem(PARAMS, EnmpcOptions(), SHORT).solve(state.x, state.z, prices, inputs)
    assert hard.success and valued.success
    assert _plan_adjusted_cost(hard, state) == pytest.approx(hard.predicted_cost, abs=1e-6)
    assert _plan_adjusted_cost(valued, state) <= _plan_adjusted_cost(hard, state) + 1e-6 * abs(hard.predicted_cost)


def test_the_valued_terminal_keeps_product_that_is_worth_more_tomorrow_than_it_cost(valued_solution):
    """At 20 then 200 currency/MWh a mol stored in the cheap hours costs ≈ 35 kJ · 20 and is credited ≈ 16 kJ · 110
    (the mean): the plan ends above the target, and its plant replay is scored as planned."""
    assert valued_solution.success
    assert valued_solution.output("n_tank_mol")[-1] > TERMINAL_TANK_MOL + 1_000.0
    outputs, energies = _replay(valued_solution.inputs)
    assert outputs[-1]["n_tank_mol"] == pytest.approx(valued_solution.output("n_tank_mol")[-1], rel=1e-5)
    assert float(SHIFT_PRICES @ energies / 3.6e9) == pytest.approx(valued_solution.predicted_cost, rel=5e-3)


def test_warm_start_from_the_shifted_solution_converges_in_few_iterations(shift_solution):
    day_start, _ = _start()
    state = day_start
    stepper = Stepper(PARAMS)
    for u in shift_solution.inputs[:4]:
        state = stepper.step(state, u).state
    tail = enmpc_problem(PARAMS, HARD, SHORT - 4)
    warm = tail.solve(state.x, state.z, SHIFT_PRICES[4:], shift_solution.inputs[3],
                      warm_start=shift_solution.warm_start.shifted(4), target_sump_mol=day_start.x[SUMP])
    assert warm.success and warm.iterations <= 10 and warm.initial_guess == "warm"
    np.testing.assert_allclose(warm.inputs, shift_solution.inputs[4:], atol=1e-4 * 20)
    # The re-solve closes the day's sump balance, not its own: it starts ≈2000 mol away from the day-start value.
    assert abs(state.x[SUMP] - day_start.x[SUMP]) > 500.0
    assert warm.states[-1, SUMP] == pytest.approx(day_start.x[SUMP], rel=1e-6)


def test_planned_terminal_sump_returns_to_its_start_value(shift_solution):
    state, inputs = _start()
    sump = shift_solution.states[:, SUMP]
    assert sump[-1] == pytest.approx(state.x[SUMP], rel=1e-6)
    assert sump.min() < state.x[SUMP] - 1_000.0  # the sump does move within the horizon
    outputs, _ = _replay(shift_solution.inputs)
    assert outputs[-1]["sump_holdup_mol"] == pytest.approx(state.x[SUMP], abs=SUMP_PLANT_TOL_MOL)
    # Without the condition the plan sells sump liquid it does not pay for: it ends lower and costs less.
    free = enmpc_problem(PARAMS, EnmpcOptions(terminal="hard", terminal_sump="free"), SHORT).solve(
        state.x, state.z, SHIFT_PRICES, inputs)
    assert free.success and free.states[-1, SUMP] < state.x[SUMP] - 500.0
    assert free.predicted_cost < shift_solution.predicted_cost
    # An explicit target (a re-solve's day-start value) replaces the start of the solve.
    target = state.x[SUMP] - 300.0
    moved = enmpc_problem(PARAMS, HARD, SHORT).solve(state.x, state.z, SHIFT_PRICES, inputs,
                                                               target_sump_mol=target)
    assert moved.success and moved.states[-1, SUMP] == pytest.approx(target, rel=1e-6)


def test_solve_rejects_prices_of_the_wrong_length():
    state, inputs = _start()
    with pytest.raises(ValueError, match="prices must be 8"):
        enmpc_problem(PARAMS, EnmpcOptions(), SHORT).solve(state.x, state.z, SHIFT_PRICES[:5], inputs)


# ------------------------------------------------------------------------------------------ closed loop


@pytest.fixture(scope="module")
def volatile_day():
    return get_set("volatile")[0]


def test_closed_loop_equals_open_loop_plan_with_a_perfect_forecast(volatile_day):
    horizon = 8  # a cold solve and one warm re-solve of the shrinking horizon
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": horizon, "resolve_every": 4,
                                                                     "terminal": "hard", "replan": "periodic"}))
    episode = run_episode(controller, volatile_day, PARAMS, steps=horizon)
    assert episode.status == "ok", episode.error
    tr = episode.trajectory
    assert [h.step for h in controller.history] == [0, 4]
    assert [h.reason for h in controller.history] == ["first", "scheduled"]
    assert all(h.status == "Solve_Succeeded" for h in controller.history)
    assert [h.warm for h in controller.history] == [False, True]
    assert list(tr.solver_status) == ["Solve_Succeeded", "plan", "plan", "plan"] * 2
    state, inputs = _start(volatile_day)
    plan = enmpc_problem(PARAMS, controller.options, horizon).solve(
        state.x, state.z, volatile_day.forecast(0, horizon), inputs, demand_mol_s=volatile_day.demand_mol_s)
    lo, hi = PARAMS.bounds.as_arrays()
    applied = tr[list(INPUT_NAMES)].to_numpy()
    np.testing.assert_allclose((applied - plan.inputs) / (hi - lo), 0.0, atol=1e-4)
    assert tr.step_cost.sum() == pytest.approx(plan.predicted_cost, rel=1e-5)
    assert tr.n_tank_mol.iloc[-1] == pytest.approx(TERMINAL_TANK_MOL, rel=1e-6)
    # The re-solve at 4 targets the day-start sump (else it would leave the open-loop plan above).
    assert plan.states[-1, SUMP] == pytest.approx(state.x[SUMP], rel=1e-6)
    assert tr.sump_holdup_mol.iloc[-1] == pytest.approx(state.x[SUMP], abs=SUMP_PLANT_TOL_MOL)


def test_a_perfect_forecast_is_solved_once_and_its_plan_played_to_the_end(volatile_day):
    """"auto" (the default) on a perfect forecast: one solve, then the plan is replayed; the plant (IDAS) stays
    within the drift tolerance of the collocation's prediction, so nothing triggers a re-solve."""
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": SHORT}))
    drifts = []
    act = controller.act

    def recording(observation):
        action = act(observation)
        drifts.append(action.stats.get("plan_drift"))
        return action

    controller.act = recording
    episode = run_episode(controller, volatile_day, PARAMS, steps=SHORT)
    assert episode.status == "ok", episode.error
    assert [(h.step, h.reason) for h in controller.history] == [(0, "first")]
    tr = episode.trajectory
    assert list(tr.solver_status) == ["Solve_Succeeded"] + ["plan"] * (SHORT - 1)
    state, inputs = _start(volatile_day)
    plan = enmpc_problem(PARAMS, controller.options, SHORT).solve(state.x, state.z, volatile_day.prices[:SHORT],
                                                                  inputs, demand_mol_s=volatile_day.demand_mol_s)
    np.testing.assert_allclose(tr[list(INPUT_NAMES)].to_numpy(), plan.inputs, atol=1e-6)
    assert 0.0 < max(drifts[1:]) < 0.1 * controller.options.drift_tol


def test_drift_from_the_plan_triggers_a_resolve(volatile_day):
    """A tolerance below the collocation's own error against IDAS: the plant leaves the plan at once, and every
    interval re-solves, warm from the shifted plan, from the measured state."""
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": 4, "replan": "once",
                                                                     "drift_tol": 1e-12}))
    episode = run_episode(controller, volatile_day, PARAMS, steps=4)
    assert episode.status == "ok", episode.error
    assert [h.reason for h in controller.history] == ["first", "drift", "drift", "drift"]
    assert all(h.success and h.drift > 1e-12 for h in controller.history[1:])
    assert all(h.warm for h in controller.history[1:])


def test_once_ignores_the_forecast_kind_and_auto_replans_an_imperfect_one(volatile_day):
    noisy = volatile_day.with_forecast("noisy", seed=3)
    once = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": SHORT, "replan": "once"}))
    assert run_episode(once, noisy, PARAMS, steps=SHORT).status == "ok"
    assert [h.reason for h in once.history] == ["first"]
    auto = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": SHORT}))
    assert run_episode(auto, noisy, PARAMS, steps=SHORT).status == "ok"
    assert [(h.step, h.reason) for h in auto.history] == [(0, "first"), (4, "scheduled")]


def test_the_cold_start_is_the_coarse_optimum_simulated_on_the_collocation_grid():
    """The primed guess satisfies the collocation equations (interpolating the coarse optimum violated them), and
    the solve from it reaches Ipopt's optimum."""
    state, inputs = _start()
    problem = enmpc_problem(PARAMS, EnmpcOptions(), SHORT)
    coarse = problem._coarse().solve(state.x, state.z, SHIFT_PRICES, inputs)
    interpolated = problem.guess_from_trajectory(coarse.states, coarse.algebraics, coarse.inputs)
    simulated = problem.simulated_guess(state.x, interpolated, PARAMS.demand_mol_s)
    n_coll = problem.m * (problem.nx + problem.nz)
    x_start = state.x / problem.x_scale
    worst = {"interpolated": 0.0, "simulated": 0.0}
    for k in range(SHORT):
        blocks = {name: w[k * problem.w_block : (k + 1) * problem.w_block]
                  for name, w in (("interpolated", interpolated), ("simulated", simulated))}
        for name, block in blocks.items():
            residual = np.asarray(problem._interval(x_start, block, PARAMS.demand_mol_s)[0]).ravel()[:n_coll]
            worst[name] = max(worst[name], float(np.abs(residual).max()))
        x_start = blocks["simulated"][problem._x_end_offset : problem._x_end_offset + problem.nx]
    assert worst["simulated"] < 1e-8 < worst["interpolated"]
    sol = problem.solve(state.x, state.z, SHIFT_PRICES, inputs)
    assert sol.status == "Solve_Succeeded" and sol.initial_guess == "coarse"


def test_noisy_forecast_is_replanned_on_what_the_controller_sees(volatile_day, monkeypatch):
    scenario = volatile_day.with_forecast("noisy", seed=3)
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": SHORT}))
    seen = []
    solve = EnmpcProblem.solve

    def spy(self, x0, z0, prices, *args, **kwargs):
        if self.options.degree > 1:  # not the implicit-Euler pre-solve of a cold start
            seen.append(np.array(prices))
        return solve(self, x0, z0, prices, *args, **kwargs)

    monkeypatch.setattr(EnmpcProblem, "solve", spy)
    episode = run_episode(controller, scenario, PARAMS, steps=SHORT)
    assert episode.status == "ok", episode.error
    assert len(seen) == 2
    np.testing.assert_array_equal(seen[0], scenario.forecast(0, STEPS_PER_DAY + 48)[:SHORT])
    np.testing.assert_array_equal(seen[1], scenario.forecast(4, STEPS_PER_DAY + 48 - 4)[: SHORT - 4])
    assert not np.allclose(seen[1], volatile_day.prices[4:SHORT])  # the noise is really there
    assert episode.trajectory.n_tank_mol.iloc[-1] == pytest.approx(TERMINAL_TANK_MOL, rel=1e-4)


def test_failed_solves_fall_back_to_steady_state_and_the_episode_goes_on(volatile_day):
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": 6, "max_iter": 1}))
    episode = run_episode(controller, volatile_day, PARAMS, steps=6)
    assert episode.status == "ok", episode.error
    tr = episode.trajectory
    assert tr.solver_failed.all()  # no plan ever: every interval retries and falls back
    assert set(tr.solver_status) == {"Maximum_Iterations_Exceeded"}
    _, steady_inputs = _start(volatile_day)
    np.testing.assert_allclose(tr[list(INPUT_NAMES)].to_numpy(), np.tile(steady_inputs, (6, 1)))
    assert len(controller.history) == 6 and not any(h.success for h in controller.history)


def test_a_solver_exception_counts_as_a_failed_solve(volatile_day, monkeypatch):
    def broken(self, *args, **kwargs):
        raise RuntimeError("Error in Function::call for 'enmpc_cold' [IpoptInterface] at .../casadi.cpp\nNaN detected")

    monkeypatch.setattr(EnmpcProblem, "solve", broken)
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": 2}))
    episode = run_episode(controller, volatile_day, PARAMS, steps=2)
    assert episode.status == "ok", episode.error
    assert episode.trajectory.solver_failed.all()
    assert all(s == "Error: NaN detected" for s in episode.trajectory.solver_status)


def test_a_failed_resolve_keeps_the_previous_plan(volatile_day, monkeypatch):
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": SHORT, "replan": "periodic"}))
    solve = EnmpcProblem.solve
    calls = []

    def fail_after_first(self, *args, **kwargs):
        sol = solve(self, *args, **kwargs)
        if self.options.degree == 1:  # the implicit-Euler pre-solve of a cold start
            return sol
        calls.append(self.n)
        if len(calls) == 1:
            return sol
        return dataclasses.replace(sol, success=False, status="Forced_Failure")

    monkeypatch.setattr(EnmpcProblem, "solve", fail_after_first)
    episode = run_episode(controller, volatile_day, PARAMS, steps=SHORT)
    assert episode.status == "ok", episode.error
    tr = episode.trajectory
    first_plan_inputs = tr[list(INPUT_NAMES)].to_numpy()[:4]
    assert not tr.solver_failed[:4].any()
    assert tr.solver_failed[4:].all()  # re-solve at 4 fails (warm, then cold), retried at 5, 6, 7
    assert calls == [SHORT, 4, 4, 3, 3, 2, 2, 1, 1]
    assert sum(tr.solver_failed) == 4
    # The stored plan is what keeps the plant going.
    state, inputs = _start(volatile_day)
    plan = solve(enmpc_problem(PARAMS, controller.options, SHORT), state.x, state.z, volatile_day.prices[:SHORT],
                 inputs)
    np.testing.assert_allclose(first_plan_inputs, plan.inputs[:4], atol=1e-6)
    np.testing.assert_allclose(tr[list(INPUT_NAMES)].to_numpy()[4:], plan.inputs[4:], atol=1e-4)


def test_actions_carry_solver_statistics(volatile_day):
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"horizon": 4}))
    controller.reset(volatile_day)
    state, inputs = _start(volatile_day)
    obs = Observation(0, 0.0, evaluate_outputs(PARAMS, state, inputs), state, inputs,
                      volatile_day.forecast(0, STEPS_PER_DAY + 48))
    action = controller.act(obs)
    assert action.solver_status == "Solve_Succeeded" and not action.solver_failed
    assert action.stats["ipopt_iterations"] >= 1
    assert 0.0 < action.stats["ipopt_time_s"] < 60.0
    assert np.isfinite(action.stats["predicted_cost"])


# ------------------------------------------------------------------------------------- real days (slow)

DAYS = ("volatile", "negative", "calm")


@pytest.fixture(scope="module")
def day_runs():
    """Closed-loop eNMPC and steady state on the first day of each set, computed once per day."""
    cache = {}

    def run(set_name):
        if set_name not in cache:
            scenario = get_set(set_name)[0]
            controller = EnmpcController(ControllerConfig("enmpc", PARAMS))
            enmpc = run_episode(controller, scenario, PARAMS)
            steady = run_episode(SteadyStateController(ControllerConfig("steady_state", PARAMS)), scenario, PARAMS)
            cache[set_name] = (scenario, controller, enmpc, steady)
        return cache[set_name]

    return run


@pytest.mark.slow
@pytest.mark.parametrize("set_name", DAYS)
def test_full_day_closed_loop_on_real_prices(day_runs, set_name):
    scenario, controller, enmpc, steady = day_runs(set_name)
    assert enmpc.status == "ok", enmpc.error
    assert steady.status == "ok", steady.error
    tr = enmpc.trajectory
    assert len(tr) == STEPS_PER_DAY
    # A perfect forecast on the plant the plan was built from: one solve, replayed without drift to the end.
    assert [h.reason for h in controller.history] == ["first"]
    assert all(h.status == "Solve_Succeeded" for h in controller.history), [h.status for h in controller.history]
    assert not tr.solver_failed.any()
    worst = _violations(tr)
    assert all(v <= REL_TOL for v in worst.values()), worst
    sump_start = _start(scenario)[0].x[SUMP]
    sump_dev = float(tr.sump_holdup_mol.iloc[-1] - sump_start)
    cost = float(tr.step_cost.sum())
    steady_cost = float(steady.trajectory.step_cost.sum())
    # Scored as every controller is: no worse than the steady state on adjusted cost.
    adjusted, steady_adjusted = (score_episode(r.trajectory, scenario, PARAMS)["adjusted_cost"]
                                 for r in (enmpc, steady))
    assert adjusted <= steady_adjusted
    # The first (full-day) solve predicts what the plant then costs.
    assert controller.history[0].predicted_cost == pytest.approx(cost, rel=5e-3)
    print(f"\n{scenario.name} [{set_name}]: eNMPC {cost:.2f}, steady state {steady_cost:.2f} {scenario.currency}, "
          f"saving {steady_cost - cost:.2f} ({100 * (steady_cost - cost) / abs(steady_cost):.1f} %); first solve "
          f"{controller.history[0].iterations} it / {controller.history[0].solve_time_s:.1f} s; worst violation "
          f"{max(worst.values()):.1e}; sump end - start {sump_dev:+.1f} mol; day {enmpc.wall_time_s:.0f} s")


@pytest.mark.slow
def test_a_free_sump_ends_the_day_elsewhere_and_cheaper(day_runs):
    """What the terminal sump condition costs: the same day closed loop with ``terminal_sump="free"``."""
    scenario = get_set(DAYS[0])[0]
    enmpc = run_episode(EnmpcController(ControllerConfig("enmpc", PARAMS, {"terminal": "hard"})), scenario, PARAMS)
    controller = EnmpcController(ControllerConfig("enmpc", PARAMS, {"terminal": "hard", "terminal_sump": "free"}))
    free = run_episode(controller, scenario, PARAMS)
    assert free.status == "ok", free.error
    assert all(h.success for h in controller.history), [h.status for h in controller.history]
    sump_start = _start(scenario)[0].x[SUMP]
    held = float(enmpc.trajectory.sump_holdup_mol.iloc[-1] - sump_start)
    loose = float(free.trajectory.sump_holdup_mol.iloc[-1] - sump_start)
    assert abs(held) <= SUMP_PLANT_TOL_MOL
    # The liquid the condition makes the day pay for (measured: +499 mol, the free sump ends on its 15 000-mol bound,
    # 500 mol above the economic start; -1 970 and -2 213 mol on the default and negative-price days).
    assert abs(loose) > 10 * SUMP_PLANT_TOL_MOL
    cost, free_cost = float(enmpc.trajectory.step_cost.sum()), float(free.trajectory.step_cost.sum())
    # A constraint more can only cost (up to closed-loop round-off, far below the measured differences).
    assert free_cost <= cost + 1e-4 * abs(cost)
    print(f"\n{scenario.name} [{DAYS[0]}]: sump end - start {held:+.1f} mol (start) vs {loose:+.1f} mol (free); "
          f"cost {cost:.3f} vs {free_cost:.3f} {scenario.currency} ({cost - free_cost:+.3f}, "
          f"{100 * (cost - free_cost) / abs(free_cost):+.2f} %); day {enmpc.wall_time_s:.0f} s vs "
          f"{free.wall_time_s:.0f} s")


@pytest.mark.slow
@pytest.mark.parametrize("set_name", DAYS)
def test_knowing_the_prices_is_worth_something_beyond_a_better_operating_point(day_runs, set_name):
    """Split the saving: a flat-price optimum (best operating point, no price response) vs the eNMPC."""
    scenario, _, enmpc, steady = day_runs(set_name)
    state, inputs = _start(scenario)
    flat_prices = np.full(STEPS_PER_DAY, float(np.mean(scenario.prices)))
    flat = enmpc_problem(PARAMS, HARD, STEPS_PER_DAY).solve(state.x, state.z, flat_prices, inputs)
    assert flat.success
    flat_cost = float(sum(step_cost(p, e / 900.0, 900.0) for p, e in zip(scenario.prices, flat.energies_j[:, 3],
                                                                          strict=True)))
    cost = score_episode(enmpc.trajectory, scenario, PARAMS)["adjusted_cost"]
    steady_cost = float(steady.trajectory.step_cost.sum())
    # The flat plan ends on both targets and is feasible for the real prices, so the optimum of the adjusted cost
    # cannot cost more (up to the regularisation).
    assert cost <= flat_cost + 1e-4 * abs(steady_cost)
    tank = enmpc.trajectory.n_tank_mol
    print(f"\n{scenario.name} [{set_name}]: steady {steady_cost:.2f} -> flat-price optimum {flat_cost:.2f} "
          f"(operating point {steady_cost - flat_cost:+.2f}) -> eNMPC {cost:.2f} (price response "
          f"{flat_cost - cost:+.2f}); tank swing {tank.min():.0f}..{tank.max():.0f} mol; mean flat-optimum inputs "
          f"{dict(zip(INPUT_NAMES, (round(float(v), 3) for v in flat.inputs.mean(axis=0)), strict=True))}")


def test_output_names_used_by_the_constraint_table_exist():
    assert all(c.output in OUTPUT_NAMES for c in PATH_CONSTRAINTS)


def test_a_requested_stop_ends_the_solve_at_the_next_iteration(monkeypatch):
    from benchmark.episode import STOP_REQUESTED

    state, inputs = _start()
    problem = enmpc_problem(PARAMS, EnmpcOptions(), SHORT)
    monkeypatch.setattr(STOP_REQUESTED, "is_set", lambda: True)
    sol = problem.solve(state.x, state.z, SHIFT_PRICES, inputs)
    assert not sol.success and sol.status == "User_Requested_Stop"
    assert sol.iterations <= 1


def test_sump_inventory_rates_are_the_plants_make_up_and_draw_down_energies():
    """docs/plant.md §5d: a flat-price day from a sump 2 000 mol below (480 mol above) the economic holdup back to
    it spends (saves) SUMP_SHORTFALL_J_PER_MOL (SUMP_SURPLUS_J_PER_MOL) per mol against a day from and to it."""
    point = economic_steady_state(PARAMS)
    prices = np.full(STEPS_PER_DAY, 100.0)
    problem = enmpc_problem(PARAMS, HARD, STEPS_PER_DAY)
    start = point.state.x[SUMP]
    base = problem.solve(point.state.x, point.state.z, prices, point.inputs, target_sump_mol=start)

    def next_day_energy_per_mol(deviation: float) -> float:
        today = problem.solve(point.state.x, point.state.z, prices, point.inputs, target_sump_mol=start + deviation)
        tomorrow = problem.solve(today.states[-1], today.algebraics[-1], prices, today.inputs[-1],
                                 target_sump_mol=start)
        assert base.success and today.success and tomorrow.success
        return (tomorrow.predicted_cost - base.predicted_cost) / 100.0 * 3.6e9 / abs(deviation)

    shortfall, surplus = next_day_energy_per_mol(-2_000.0), -next_day_energy_per_mol(480.0)
    print(f"\nsump inventory rates: shortfall {shortfall:.0f} J/mol, surplus {surplus:.0f} J/mol")
    assert shortfall == pytest.approx(SUMP_SHORTFALL_J_PER_MOL, rel=0.03)
    assert surplus == pytest.approx(SUMP_SURPLUS_J_PER_MOL, rel=0.03)
    rates = inventory_rates(PARAMS, PARAMS.demand_mol_s, TERMINAL_TANK_MOL)
    assert (rates.sump_shortfall_j_per_mol, rates.sump_surplus_j_per_mol) == (SUMP_SHORTFALL_J_PER_MOL,
                                                                               SUMP_SURPLUS_J_PER_MOL)
    below, above = target_calculator(PARAMS).marginal_energies_j_per_mol()
    assert (rates.tank_surplus_j_per_mol, rates.tank_shortfall_j_per_mol) == (below, above)
