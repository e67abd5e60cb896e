"""The LMPC as a specification: DPP form, backend agreement, tracking on the real plant, failure handling."""

from __future__ import annotations

import itertools
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from baselines.lmpc import (
    CONTROLLED_OUTPUTS,
    Lmpc,
    LmpcController,
    LmpcOptions,
    PredictionModel,
    balanced_basis,
    prediction_matrices,
    product_range,
)
from baselines.lmpc.qp import CondensedQp
from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.controller import ControllerConfig, make_controller
from benchmark.episode import run_episode
from benchmark.plant import (
    PlantParameters,
    Stepper,
    economic_steady_state,
    evaluate_outputs,
    linearise,
    steady_state,
)
from benchmark.scenarios import get_set

PARAMS = PlantParameters()
# Setpoint steps used by several tests: across the range, including both of its ends.
STEPS = (15.0, 22.0, 16.0)
SEGMENT = 12  # intervals per setpoint (3 h)
# A setpoint step has settled once the product stays within 2 % of the step size (at least 0.05 mol/s).
SETTLE_FRACTION, SETTLE_FLOOR_MOL_S = 0.02, 0.05
SETTLE_BOUND_INTERVALS = 3  # measured: 1-2 intervals with the default weights


@pytest.fixture(scope="module")
def stepper() -> Stepper:
    return Stepper(PARAMS)


@pytest.fixture(scope="module")
def lmpc() -> Lmpc:
    return Lmpc(PARAMS, LmpcOptions())


def closed_loop(lmpc: Lmpc, stepper: Stepper, setpoints, on_step=None) -> dict[str, np.ndarray]:
    """Plant + LMPC from the LMPC's reference steady state with the setpoint held per interval (no preview)."""
    state, inputs = lmpc.reference_state, lmpc.reference_inputs
    outputs, solutions = [], []
    for sp in setpoints:
        if on_step is not None:
            on_step(state, inputs, sp)
        sol = lmpc.solve(state, inputs, sp)
        inputs = sol.inputs
        result = stepper.step(state, inputs)
        state = result.state
        outputs.append([result.outputs[n] for n in CONTROLLED_OUTPUTS])
        solutions.append(sol)
    y = np.array(outputs)
    return {"y": y, "solutions": solutions, **{n: y[:, i] for i, n in enumerate(CONTROLLED_OUTPUTS)}}


def settling_intervals(product: np.ndarray, setpoints: np.ndarray, start_value: float) -> list[int]:
    """Intervals after each setpoint step until the product stays within the settling band."""
    edges = [0, *(k for k in range(1, len(setpoints)) if setpoints[k] != setpoints[k - 1]), len(setpoints)]
    result, previous = [], start_value
    for a, b in itertools.pairwise(edges):
        sp = setpoints[a]
        band = max(SETTLE_FRACTION * abs(sp - previous), SETTLE_FLOOR_MOL_S)
        inside = np.abs(product[a:b] - sp) <= band
        settled = next((i + 1 for i in range(b - a) if inside[i:].all()), b - a + 1)
        result.append(settled)
        previous = sp
    return result


def table1_violations(trajectory) -> dict[str, int]:
    return {
        c.name: int(((trajectory[c.output] < c.lower) | (trajectory[c.output] > c.upper)).sum())
        for c in PATH_CONSTRAINTS
    }


def test_product_range_ends_are_feasible_steady_states():
    lo, hi = product_range(PARAMS)
    (n_mac_lo, xi_tur_lo, xi_top_lo, _), (n_mac_hi, xi_tur_hi, xi_top_hi, _) = PARAMS.bounds.as_arrays()
    # At steady state the product is the column's top draw, (1 - xi_tur) n_mac (1 - xi_top): the low end is the
    # box corner with least air, most turbine flow and most reflux.
    assert lo == pytest.approx((1.0 - xi_tur_hi) * n_mac_lo * (1.0 - xi_top_hi), rel=1e-9)
    # The high end (most air, no turbine flow) stops where the steady-state impurity reaches 90 % of the bound,
    # below the corner with the least reflux (xi_top = 0.51 would give > 1500 ppm), and exactly there: a little
    # more product would exceed it.
    assert lo < hi < (1.0 - xi_tur_lo) * n_mac_hi * (1.0 - xi_top_lo)

    def impurity_at_full_air(product: float) -> float:
        state, u = steady_state(PARAMS, n_mac_hi, xi_tur_lo, 1.0 - product / ((1.0 - xi_tur_lo) * n_mac_hi))
        return evaluate_outputs(PARAMS, state, u)["impurity_ppm"]

    assert impurity_at_full_air(hi) == pytest.approx(0.9 * 1500.0, abs=1e-3)
    assert impurity_at_full_air(hi + 0.01) > 0.9 * 1500.0
    for n_mac, xi_tur, product in ((n_mac_lo, xi_tur_hi, lo), (n_mac_hi, xi_tur_lo, hi)):
        xi_top = 1.0 - product / ((1.0 - xi_tur) * n_mac)
        state, u = steady_state(PARAMS, n_mac, xi_tur, xi_top)
        y = evaluate_outputs(PARAMS, state, u)
        assert y["impurity_ppm"] <= 1350.0 + 1e-6
        assert 2.0 <= y["dt_irc_k"] <= 5.0


def test_cvxpy_problem_is_dpp(lmpc):
    problem, params, _ = lmpc.cvxpy_problem()
    assert problem.is_dpp()
    assert set(params) == {"g_track", "f_track", "g_soft", "soft_lo", "soft_hi", "v_prev", "v_target"}


def test_backends_agree_on_every_qp_of_a_day(lmpc, stepper):
    """Direct PIQP and cvxpy+PIQP solve the same QP: inputs agree to 5e-4 of the input range on all 96 QPs.

    At the economic point the turbine split and the reflux fraction sit on their bounds; there the two
    interior-point formulations stop at different distances from the bound (measured ≤ 2.2e-4 of the range;
    away from active bounds they agree to < 1e-6).
    """
    setpoints = np.repeat([18.24, 15.0, 22.0, 16.0, product_range(PARAMS)[1], 13.0], 16)
    worst = []

    def compare(state, inputs, sp):
        data = lmpc.qp_data(state, inputs, sp)
        direct, via_cvxpy = lmpc.solve_qp(data, "piqp"), lmpc.solve_qp(data, "cvxpy")
        assert direct.ok and via_cvxpy.ok, (direct.status, via_cvxpy.status)
        diff = np.abs(lmpc.inputs_from_v(direct.v) - lmpc.inputs_from_v(via_cvxpy.v)) / lmpc.input_range
        worst.append(diff.max())

    closed_loop(lmpc, stepper, setpoints, on_step=compare)
    assert len(worst) == 96
    assert max(worst) <= 5e-4, f"worst relative input difference {max(worst):.2e}"


def test_holds_demand_for_a_day_without_violations():
    scenario = get_set("default")[0]
    controller = make_controller(ControllerConfig(name="lmpc", params=PARAMS))
    result = run_episode(controller, scenario, PARAMS)
    traj = result.trajectory
    assert result.status == "ok", result.error
    assert len(traj) == 96 and not traj["solver_failed"].any()
    assert table1_violations(traj) == {c.name: 0 for c in PATH_CONSTRAINTS}
    np.testing.assert_allclose(traj["product_mol_s"], scenario.demand_mol_s, atol=1e-3)
    assert abs(traj["n_tank_mol"].iloc[-1] - scenario.initial_tank_mol) < 100.0


def test_tracks_setpoint_steps_on_the_real_plant():
    """15 -> 22 -> 16 mol/s through the registered controller and run_episode: settles fast, no violations."""
    schedule = np.concatenate([np.repeat(STEPS, SEGMENT), np.full(96 - SEGMENT * len(STEPS), 18.24)])
    controller = make_controller(
        ControllerConfig(name="lmpc", params=PARAMS, options={"setpoint_schedule": schedule.tolist()})
    )
    scenario = get_set("default")[0]
    result = run_episode(controller, scenario, PARAMS)
    traj = result.trajectory
    assert result.status == "ok", result.error
    settle = settling_intervals(traj["product_mol_s"].to_numpy(), schedule, 18.24)
    assert max(settle) <= SETTLE_BOUND_INTERVALS, settle
    assert table1_violations(traj) == {c.name: 0 for c in PATH_CONSTRAINTS}
    assert not traj["solver_failed"].any()
    # Back at demand the LMPC tracks the economic steady state at the demand, the plant's own optimum, and without
    # disturbances converges to it: 2 h after the last step every output stays in the settling band (2 % of the
    # target), and 13 h later it is there to 0.1 %.
    target = economic_steady_state(PARAMS, demand_mol_s=scenario.demand_mol_s).outputs
    tail = traj.iloc[SEGMENT * len(STEPS) + 8:]
    for name in ("impurity_ppm", "dt_irc_k", "sump_holdup_mol"):
        assert np.all(np.abs(tail[name] - target[name]) <= SETTLE_FRACTION * abs(target[name])), name
        assert tail[name].iloc[-1] == pytest.approx(target[name], rel=1e-3), name


def test_tracks_the_ends_of_the_product_range(lmpc, stepper):
    lo, hi = product_range(PARAMS)
    setpoints = np.repeat([hi, lo, hi], SEGMENT)
    run = closed_loop(lmpc, stepper, setpoints)
    settle = settling_intervals(run["product_mol_s"], setpoints, 18.24)
    assert max(settle) <= SETTLE_BOUND_INTERVALS + 1, settle
    assert run["impurity_ppm"].max() < 1500.0
    assert run["dt_irc_k"].min() > 2.0 and run["dt_irc_k"].max() < 5.0
    assert run["sump_holdup_mol"].min() > 5_000.0 and run["sump_holdup_mol"].max() < 15_000.0
    assert not any(s.failed for s in run["solutions"])


def test_successive_linearisation_predicts_better_than_fixed(stepper):
    """The design choice, measured: one-step impurity prediction errors over steps across the range."""
    lo, hi = product_range(PARAMS)
    setpoints = np.repeat([15.0, 22.0, hi, lo, 18.24], 6)
    worst = {}
    for mode in ("successive", "fixed"):
        run = closed_loop(Lmpc(PARAMS, LmpcOptions(linearisation=mode)), stepper, setpoints)
        predicted = np.array([s.predicted_outputs[0] for s in run["solutions"]])
        worst[mode] = np.abs(predicted - run["y"]).max(axis=0)
    i_imp, i_sump = CONTROLLED_OUTPUTS.index("impurity_ppm"), CONTROLLED_OUTPUTS.index("sump_holdup_mol")
    assert worst["successive"][i_imp] < 0.5 * worst["fixed"][i_imp], worst
    assert worst["successive"][i_imp] < 250.0, worst
    assert worst["successive"][i_sump] < 100.0, worst


def test_reduced_model_keeps_predictions(lmpc, stepper):
    """Balanced truncation to 8 states (sump integrator kept, basis from the nominal point), off nominal.

    Measured at four operating points across the range: order 8 keeps every output's step-response matrix
    within 3.5 % and the free response within 60 mol sump / 0.03 K; order 6 is off by 22 % and 1800 mol, hence
    the default of no truncation (the condensed QP's size does not depend on the state dimension).
    """
    reduced = Lmpc(PARAMS, LmpcOptions(reduced_order=8))
    v, w = reduced._basis
    np.testing.assert_allclose(w @ v, np.eye(8), atol=1e-8)
    inputs = np.array([45.0, 0.03, 0.515, 1.3])
    state, _ = steady_state(PARAMS)
    for _ in range(3):
        state = stepper.step(state, inputs).state
    full_data, red_data = lmpc.qp_data(state, inputs, 21.0), reduced.qp_data(state, inputs, 21.0)
    n = lmpc.options.horizon
    g_full, g_red = full_data.gamma.reshape(n, 4, -1), red_data.gamma.reshape(n, 4, -1)
    for i in range(4):
        scale = np.abs(g_full[:, i]).max()
        assert np.abs(g_full[:, i] - g_red[:, i]).max() <= 0.05 * scale, CONTROLLED_OUTPUTS[i]
    free_err = np.abs(full_data.free - red_data.free).reshape(n, 4).max(axis=0)
    assert free_err[0] < 1e-9 and free_err[1] < 0.05 and free_err[2] < 0.05 and free_err[3] < 100.0, free_err


def step_by_step_predictions(m: PredictionModel, dx0: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The predictions' definition, one interval after the other: x_{j+1} = A x_j + B Δu_j + offset,
    y_j = C x_{j+1} + D Δu_j."""
    n, ny, nu = m.a.shape[0], m.c.shape[0], m.b.shape[1]
    gamma = np.zeros((horizon * ny, horizon * nu))
    for i in range(horizon):  # column block i: the response to a unit Δu_i alone, from x_0 = 0
        for k in range(nu):
            x = np.zeros(n)
            for j in range(horizon):
                du = np.eye(nu)[k] if j == i else np.zeros(nu)
                x = m.a @ x + m.b @ du
                gamma[j * ny:(j + 1) * ny, i * nu + k] = m.c @ x + m.d @ du
    free, x = np.zeros(horizon * ny), dx0
    for j in range(horizon):
        x = m.a @ x + m.offset
        free[j * ny:(j + 1) * ny] = m.c @ x
    return gamma, free


@pytest.mark.parametrize(("n", "horizon"), [(60, 16), (5, 1), (9, 2), (12, 7), (8, 33)])
def test_prediction_matrices_follow_the_model_step_by_step(n, horizon):
    rng = np.random.default_rng(n + horizon)
    a = rng.standard_normal((n, n))
    a *= 0.97 / np.abs(np.linalg.eigvals(a)).max()
    m = PredictionModel(a=a, b=rng.standard_normal((n, 4)), c=rng.standard_normal((4, n)),
                        d=rng.standard_normal((4, 4)), offset=rng.standard_normal(n), x0=np.zeros(n),
                        y0=np.zeros(4), u0=np.zeros(4))
    dx0 = rng.standard_normal(n)
    gamma, free = prediction_matrices(m, dx0, horizon)
    ref_gamma, ref_free = step_by_step_predictions(m, dx0, horizon)
    np.testing.assert_allclose(gamma, ref_gamma, rtol=0, atol=1e-12 * np.abs(ref_gamma).max())
    np.testing.assert_allclose(free, ref_free, rtol=0, atol=1e-12 * np.abs(ref_free).max())


def test_kept_piqp_solver_solves_like_a_fresh_one(stepper):
    """The solver kept between QPs (its data updated: everything after a re-linearisation, only the vectors for
    a new setpoint at the same point) returns what a newly built solver does, to round-off."""
    lmpc = Lmpc(PARAMS, LmpcOptions())
    worst = []

    def compare(state, inputs, sp):
        for setpoint in (sp, sp + 0.5):  # the second QP has the first's matrices
            data = lmpc.qp_data(state, inputs, setpoint)
            kept, fresh = lmpc.solve_qp(data), CondensedQp(lmpc.options, lmpc.structure).solve(data)
            assert kept.ok and fresh.ok
            worst.append(np.abs(kept.v - fresh.v).max())

    closed_loop(lmpc, stepper, np.repeat([18.24, 15.0, 22.0], 3), on_step=compare)
    assert max(worst) <= 1e-9, worst


def test_kept_linearisation_decides_like_a_fresh_one(stepper):
    """Within relinearise_tol of its point the kept model decides as a re-linearisation would, to 1e-6 of the
    input range (measured ≤ 1e-7 for distances ≤ 1e-5 over 16 days); beyond it the model is re-linearised."""
    options = LmpcOptions()
    kept, fresh = Lmpc(PARAMS, options), Lmpc(PARAMS, replace(options, relinearise_tol=0.0))
    outcomes = []

    def compare(state, inputs, sp):
        model = kept._matrices.model if kept._matrices is not None else None
        distance = np.inf if model is None else kept.linearisation_distance(model, state, inputs)
        ours, theirs = kept.solve(state, inputs, sp), fresh.solve(state, inputs, sp)
        relinearised = kept._matrices.model is not model
        assert relinearised == (distance > options.relinearise_tol), distance
        if not relinearised:
            assert (np.abs(ours.inputs - theirs.inputs) / kept.input_range).max() <= 1e-6, distance
        outcomes.append(relinearised)

    # Held demand from the reference state (the plant barely moves), a step to 20 mol/s, settling at 20.
    closed_loop(kept, stepper, np.repeat([18.24, 20.0], [8, 10]), on_step=compare)
    assert 2 <= sum(outcomes) <= len(outcomes) - 4, outcomes


def test_reset_repeats_a_new_lmpcs_decisions_exactly(stepper):
    """After reset the kept model and solver are gone: the same decisions as a new LMPC's, to the last bit."""
    lmpc = Lmpc(PARAMS, LmpcOptions())
    first = closed_loop(lmpc, stepper, [18.24, 20.0, 20.0, 16.0])
    lmpc.reset()
    again = closed_loop(lmpc, stepper, [18.24, 20.0, 20.0, 16.0])
    for a, b in zip(first["solutions"], again["solutions"], strict=True):
        np.testing.assert_array_equal(a.inputs, b.inputs)


def test_linearise_in_threads_equals_linearise_in_turn(nominal):
    """linearise fills preallocated per-thread buffers: threads must not see each other's."""
    state, inputs = nominal
    points = [(state, inputs + np.array([k, 0.0, 0.0, 0.0])) for k in range(8)]
    in_turn = [linearise(PARAMS, s, u) for s, u in points]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(lambda p: linearise(PARAMS, *p), points * 4))
    for k, lin in enumerate(threaded):
        ref = in_turn[k % len(points)]
        for name in ("a", "b", "c", "d", "f0", "y0"):
            np.testing.assert_array_equal(getattr(lin, name), getattr(ref, name), err_msg=name)


def test_balanced_basis_needs_more_states_than_integrators():
    a = np.diag([1.0, 0.5, 0.1])
    b = np.ones((3, 1))
    c = np.ones((1, 3))
    with pytest.raises(ValueError, match="integrating"):
        balanced_basis(a, b, c, order=1)


def test_failed_qp_applies_previous_input_and_is_counted(lmpc, stepper):
    """A real PIQP failure (iteration limit 1) returns the previous input, flagged; the episode goes on."""
    state, _ = steady_state(PARAMS)
    starved = Lmpc(PARAMS, LmpcOptions(qp_max_iter=1))
    previous = np.array([41.0, 0.05, 0.52, 1.0])
    sol = starved.solve(state, previous, 22.0)
    assert sol.failed and "MAX_ITER" in sol.status
    np.testing.assert_array_equal(sol.inputs, previous)

    controller = make_controller(ControllerConfig(name="lmpc", params=PARAMS, options={"qp_max_iter": 1}))
    result = run_episode(controller, get_set("default")[0], PARAMS, steps=4)
    assert result.status == "ok" and len(result.trajectory) == 4
    assert result.trajectory["solver_failed"].all()
    assert (result.trajectory["solver_status"] != "ok").all()


def test_cvxpy_solver_error_is_counted(lmpc, monkeypatch):
    import cvxpy as cp

    problem, _, _ = lmpc.cvxpy_problem()

    def broken(*args, **kwargs):
        raise cp.error.SolverError("forced")

    monkeypatch.setattr(problem, "solve", broken)
    state, inputs = steady_state(PARAMS)
    data = lmpc.qp_data(state, inputs, 20.0)
    result = lmpc.solve_qp(data, "cvxpy")
    assert not result.ok and "forced" in result.status


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"horizn": 10}, "valid options"),
        ({"backend": "osqp"}, "backend"),
        ({"horizon": 4, "control_horizon": 6}, "control_horizon"),
        ({"reduced_order": 1}, "reduced_order"),
        ({"w_move": [1.0, 1.0]}, "w_move"),
        ({"w_product": -1.0}, "weights"),
        ({"linearisation": "exact"}, "linearisation"),
        ({"relinearise_tol": -1e-6}, "relinearise_tol"),
    ],
)
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        LmpcOptions.from_mapping(options)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"setpoint_mol_s": 30.0}, "outside the feasible range"),
        ({"setpoint_schedule": [18.0] * 10}, "96 finite values"),
        ({"setpoint_mol_s": 18.0, "setpoint_schedule": [18.0] * 96}, "either"),
        ({"setpoint": 18.0}, "setpoint_mol_s"),
    ],
)
def test_bad_controller_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        LmpcController(ControllerConfig(name="lmpc", params=PARAMS, options=options))


def test_preview_moves_before_a_scheduled_step():
    schedule = np.concatenate([np.full(10, 18.24), np.full(86, 22.0)])
    products = {}
    for preview in (False, True):
        options = {"setpoint_schedule": schedule.tolist(), "preview": preview}
        controller = make_controller(ControllerConfig(name="lmpc", params=PARAMS, options=options))
        traj = run_episode(controller, get_set("default")[0], PARAMS, steps=11).trajectory
        products[preview] = traj["product_mol_s"].to_numpy()
    assert abs(products[False][9] - 18.24) < 1e-3  # without preview nothing moves before the step
    # With it the LMPC anticipates the step a little (the product responds at once, so early moves only
    # spread the move cost): measured +0.009 mol/s one interval ahead.
    assert products[True][9] > 18.24 + 0.004
    assert abs(products[False][10] - 22.0) < 0.1
