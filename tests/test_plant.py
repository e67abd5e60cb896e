"""Validation of the shared plant model: steady states against the specification, physical behaviour over the
input box, mole balances over a simulated day, the linearisation against finite differences of the stepper,
determinism, input checking, failure reporting and the plant overview."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from benchmark.cache import CACHE_ENV
from benchmark.plant import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    PlantError,
    PlantParameters,
    PlantState,
    StateLayout,
    Stepper,
    StepResult,
    consistent_algebraics,
    evaluate_outputs,
    linearise,
    plant_functions,
    simulator,
    steady_state,
)
from benchmark.plant.compiled import JIT_ENV, jit_enabled
from benchmark.plant.overview import OVERVIEW_OUTPUTS, format_overview, plant_overview

COMPONENTS = ("n2", "o2", "ar")
DAY_STEPS = 96
# Levels of the 3x3x3 steady-state grid: lower bound, midpoint, upper bound, so the 8 box corners are included.
GRID_LEVELS = 3


# --------------------------------------------------------------------------------------------------- helpers


def layout(params: PlantParameters) -> StateLayout:
    return plant_functions(params).layout


def liquid_fractions(state: PlantState, lay: StateLayout) -> np.ndarray:
    """(N2, O2, Ar) liquid mole fractions of every tray, the kettle and the sump, one row each."""
    x = state.x
    totals = np.concatenate([x[lay.tray_holdup()], [x[lay.kettle], x[lay.sump]]])
    o2 = np.concatenate([x[lay.tray_o2()], [x[lay.kettle + 1], x[lay.sump + 1]]])
    ar = np.concatenate([x[lay.tray_ar()], [x[lay.kettle + 2], x[lay.sump + 2]]])
    return np.column_stack([totals - o2 - ar, o2, ar]) / totals[:, None]


def vessel_holdups(state: PlantState, lay: StateLayout) -> np.ndarray:
    """Total holdups of every tray, the kettle and the sump."""
    return np.concatenate([state.x[lay.tray_holdup()], [state.x[lay.kettle], state.x[lay.sump]]])


def component_holdups(x: np.ndarray, lay: StateLayout) -> np.ndarray:
    """(N2, O2, Ar) inventory of column, kettle and sump; N2 = total - O2 - Ar (the layout stores no N2)."""
    total = x[lay.tray_holdup()].sum() + x[lay.kettle] + x[lay.sump]
    o2 = x[lay.tray_o2()].sum() + x[lay.kettle + 1] + x[lay.sump + 1]
    ar = x[lay.tray_ar()].sum() + x[lay.kettle + 2] + x[lay.sump + 2]
    return np.array([total - o2 - ar, o2, ar])


def physical_violations(params: PlantParameters, state: PlantState, inputs: np.ndarray) -> list[str]:
    """Everything about a state that is not physical; empty if it is fine."""
    lay = layout(params)
    problems = []
    fracs = liquid_fractions(state, lay)
    if not (np.all(np.isfinite(fracs)) and fracs.min() >= 0.0 and fracs.max() <= 1.0):
        problems.append(f"liquid mole fractions outside [0, 1]: min {fracs.min():.3g}, max {fracs.max():.3g}")
    holdups = vessel_holdups(state, lay)
    if holdups.min() <= 0.0:
        problems.append(f"non-positive holdup {holdups.min():.3g} mol")
    p_top = state.z[lay.p_top]
    pressures = [p_top, p_top + params.dp_column_bar]
    if not all(6.0 <= p <= 10.0 for p in pressures):
        problems.append(f"column pressure {pressures} outside 6-10 bar")
    temps = state.z[: lay.p_top]  # trays, kettle, sump
    if not (temps.min() >= 70.0 and temps.max() <= 130.0):
        problems.append(f"temperatures outside 70-130 K: {temps.min():.2f}-{temps.max():.2f}")
    lo, hi = params.bounds.f_drain_mol_s
    if not lo <= inputs[3] <= hi:
        problems.append(f"drain {inputs[3]:.3g} mol/s outside [{lo}, {hi}]")
    return problems


def grid_points(params: PlantParameters) -> list[tuple[float, float, float]]:
    b = params.bounds
    axes = [np.linspace(*b.n_mac_mol_s, GRID_LEVELS), np.linspace(*b.xi_tur, GRID_LEVELS),
            np.linspace(*b.xi_top, GRID_LEVELS)]
    return [tuple(float(v) for v in p) for p in itertools.product(*axes)]


def day_inputs(params: PlantParameters, drain_nominal: float, seed: int = 7) -> np.ndarray:
    """96 input vectors inside the box, a new random level every 4 steps (a step change every hour).

    The drain moves ±0.4 mol/s around the balancing drain so that the sump stays well inside its range.
    """
    rng = np.random.default_rng(seed)
    lo, hi = params.bounds.as_arrays()
    levels = rng.uniform(lo, hi, size=(DAY_STEPS // 4, 4))
    levels[:, 3] = np.clip(drain_nominal + rng.uniform(-0.4, 0.4, DAY_STEPS // 4), lo[3], hi[3])
    return np.repeat(levels, 4, axis=0)


def simulate(stepper: Stepper, state: PlantState, inputs: np.ndarray) -> list[StepResult]:
    results = []
    for u in inputs:
        results.append(stepper.step(state, u))
        state = results[-1].state
    return results


def output_vector(params: PlantParameters, state: PlantState, inputs: np.ndarray) -> np.ndarray:
    """Outputs after re-solving the algebraics for the given state and inputs."""
    values = evaluate_outputs(params, consistent_algebraics(params, state, inputs), inputs)
    return np.array([values[name] for name in OUTPUT_NAMES])


def relative_error(fd: np.ndarray, predicted: np.ndarray, weights: np.ndarray | None = None) -> float:
    w = np.ones_like(predicted) if weights is None else weights
    return float(np.linalg.norm(w * (fd - predicted)) / np.linalg.norm(w * predicted))


# ------------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def box_steady_states(params):
    """Steady states on the 3x3x3 grid over (n_MAC, xi_tur, xi_top), keyed by the point."""
    return {point: steady_state(params, *point) for point in grid_points(params)}


@pytest.fixture(scope="module")
def day(params, nominal):
    """One simulated day from the nominal steady state: (inputs, results)."""
    state, u0 = nominal
    inputs = day_inputs(params, float(u0[3]))
    return inputs, simulate(Stepper(params), state, inputs)


# ------------------------------------------------------------------------------------ nominal steady state


def test_nominal_steady_state_matches_specification(params, nominal):
    state, inputs = nominal
    out = evaluate_outputs(params, state, inputs)
    np.testing.assert_allclose(inputs[:3], [40.0, 0.05, 0.52])
    assert 7.7 <= out["p_top_bar"] <= 8.3
    assert 400.0 <= out["impurity_ppm"] <= 1000.0
    assert 3.0 <= out["dt_irc_k"] <= 4.0
    assert abs(out["product_mol_s"] - 19.0) <= 1.0
    assert abs(out["p_comp_w"] - 0.30e6) <= 0.05 * 0.30e6
    # At the nominal point product equals the nominal demand, so the liquefier only idles.
    assert out["product_mol_s"] == pytest.approx(params.demand_mol_s, rel=1e-12)
    assert 0.28e6 <= out["p_net_w"] <= 0.33e6
    assert 0.0 <= inputs[3] <= 2.0
    assert physical_violations(params, state, inputs) == []


def test_nominal_steady_state_is_a_fixed_point_of_the_stepper(params, nominal):
    state, inputs = nominal
    result = Stepper(params).step(state, inputs)
    scale = np.abs(state.x) + 1.0
    assert np.max(np.abs(result.state.x - state.x) / scale) < 1e-6
    # Constant power over the interval: the integrated energy is the instantaneous power times dt.
    out = evaluate_outputs(params, state, inputs)
    for name in ("comp", "liq", "tur", "net"):
        assert result.mean_power_w(name) == pytest.approx(out[f"p_{name}_w"], rel=1e-6, abs=1e-3)


# --------------------------------------------------------------------------------------------- input box


def test_steady_states_over_the_box_are_physical(params, box_steady_states):
    assert len(box_steady_states) == GRID_LEVELS**3
    b = params.bounds
    corners = set(itertools.product(b.n_mac_mol_s, b.xi_tur, b.xi_top))
    assert corners <= set(box_steady_states), "the grid must contain the 8 corners of the box"
    failures = {p: v for p, (s, u) in box_steady_states.items() if (v := physical_violations(params, s, u))}
    assert failures == {}


def _output_over_grid(params, box_steady_states, name: str) -> np.ndarray:
    """Output on the grid as an array indexed [n_mac, xi_tur, xi_top]."""
    values = [evaluate_outputs(params, s, u)[name] for s, u in box_steady_states.values()]
    return np.array(values).reshape((GRID_LEVELS,) * 3)


def test_impurity_falls_as_xi_top_rises(params, box_steady_states):
    impurity = _output_over_grid(params, box_steady_states, "impurity_ppm")
    assert np.all(np.diff(impurity, axis=2) < 0.0)


@pytest.mark.parametrize("name", ["dt_irc_k", "p_comp_w"])
def test_output_rises_with_air_flow(params, box_steady_states, name):
    values = _output_over_grid(params, box_steady_states, name)
    assert np.all(np.diff(values, axis=0) > 0.0)


# docs/plant.md §4.3 table (xi_tur = 0): ΔT_IRC at (n_MAC, xi_top).
SPEC_DT_IRC = {
    (30.0, 0.51): 2.57, (30.0, 0.54): 2.73,
    (40.0, 0.51): 3.43, (40.0, 0.52): 3.50, (40.0, 0.54): 3.63,
    (50.0, 0.51): 4.29, (50.0, 0.54): 4.54,
}


@pytest.mark.parametrize(("n_mac", "xi_top"), list(SPEC_DT_IRC))
def test_dt_irc_matches_specification_table(params, n_mac, xi_top):
    state, inputs = steady_state(params, n_mac, 0.0, xi_top)
    # The table holds T_boil at 96.9 K; the model lets it follow the sump composition, hence ±0.15 K.
    assert evaluate_outputs(params, state, inputs)["dt_irc_k"] == pytest.approx(SPEC_DT_IRC[n_mac, xi_top], abs=0.15)


# ------------------------------------------------------------------------------------- day: mole balances


def test_day_stays_physical_and_inputs_vary(params, day):
    inputs, results = day
    assert len(results) == DAY_STEPS
    assert len(np.unique(inputs, axis=0)) == DAY_STEPS // 4
    lo, hi = params.bounds.as_arrays()
    assert np.all(inputs >= lo) and np.all(inputs <= hi)
    for k, (u, r) in enumerate(zip(inputs, results, strict=True)):
        assert physical_violations(params, r.state, u) == [], f"step {k}"


def _day_integrals(results: list[StepResult]) -> dict[str, float]:
    return {name: math.fsum(r.integrals[name] for r in results) for name in results[0].integrals}


def test_day_component_balances_close(params, nominal, day):
    """Column, kettle and sump: Δ inventory_i = feed_i - waste_i - drain_i - product_i."""
    lay = layout(params)
    _, results = day
    q = _day_integrals(results)
    change = component_holdups(results[-1].state.x, lay) - component_holdups(nominal[0].x, lay)
    flows = np.array([q[f"feed_{c}_mol"] - q[f"waste_{c}_mol"] - q[f"drain_{c}_mol"] - q[f"product_{c}_mol"]
                      for c in COMPONENTS])
    throughput = sum(q[f"feed_{c}_mol"] for c in COMPONENTS)
    assert np.max(np.abs(change - flows)) / throughput <= 1e-6
    # The day is not trivially balanced: the inventories really move.
    assert np.max(np.abs(change)) > 100.0


def test_day_total_balance_including_tank_closes(params, nominal, day):
    """Column, kettle, sump and tank: Δ(Σ M + N_tank) = feed - waste - drain - demand."""
    lay = layout(params)
    _, results = day
    q = _day_integrals(results)
    x0, x1 = nominal[0].x, results[-1].state.x
    change = component_holdups(x1, lay).sum() - component_holdups(x0, lay).sum() + x1[lay.tank] - x0[lay.tank]
    feed = sum(q[f"feed_{c}_mol"] for c in COMPONENTS)
    flows = feed - sum(q[f"waste_{c}_mol"] + q[f"drain_{c}_mol"] for c in COMPONENTS) - q["demand_mol"]
    assert abs(change - flows) / feed <= 1e-6
    assert q["demand_mol"] == pytest.approx(params.demand_mol_s * DAY_STEPS * 900.0, rel=1e-12)


def test_tank_integrates_production_minus_demand(params, nominal, day):
    lay = layout(params)
    inputs, results = day
    previous = nominal[0].x[lay.tank]
    for k, (u, r) in enumerate(zip(inputs, results, strict=True)):
        product = (1.0 - u[1]) * (1.0 - u[2]) * u[0]
        expected = (product - params.demand_mol_s) * r.dt_s
        assert r.outputs["product_mol_s"] == pytest.approx(product, rel=1e-12)
        # Relative to the interval's production (≈1.6e4 mol): the tank derivative is constant in an interval.
        assert abs(r.state.x[lay.tank] - previous - expected) <= 1e-6 * product * r.dt_s, f"step {k}"
        previous = r.state.x[lay.tank]


def test_same_day_twice_is_bit_identical(params, nominal, day):
    inputs, first = day
    again = simulate(Stepper(params), nominal[0], inputs)
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a.state.x, b.state.x) and np.array_equal(a.state.z, b.state.z)
        assert a.integrals == b.integrals


def test_compiled_plant_gives_the_uncompiled_day_to_the_digit(params, nominal, day, monkeypatch, tmp_path):
    """The compiled integrator and outputs (the default where gcc is found) against CasADi's virtual machine,
    then compiled anew into an empty cache, then loaded from the files that compile wrote."""
    if not jit_enabled():
        pytest.skip("no C compiler here: the plant runs uncompiled")
    inputs, default_day = day
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))

    def day_with_fresh_functions(jit: str) -> list[StepResult]:
        monkeypatch.setenv(JIT_ENV, jit)
        simulator._integrator.cache_clear()
        simulator._output_function.cache_clear()
        return simulate(Stepper(params), nominal[0], inputs)

    uncompiled = day_with_fresh_functions("0")
    assert not any(tmp_path.iterdir())
    compiled_now = day_with_fresh_functions("1")
    assert sorted(p.name.split("-")[0] for p in tmp_path.iterdir()) == ["plant_outputs", "plant_step"]
    loaded = day_with_fresh_functions("1")
    for a, *others in zip(default_day, uncompiled, compiled_now, loaded, strict=True):
        for b in others:
            assert np.array_equal(a.state.x, b.state.x) and np.array_equal(a.state.z, b.state.z)
            assert a.integrals == b.integrals and a.outputs == b.outputs


# ------------------------------------------------------------------------------------------ linearisation

# Central-difference half-steps per input, chosen from a sweep over 1e-4..1e-1 of the input range: smaller
# steps let the tight stepper's noise grow (error ∝ 1/h), larger steps of xi_top show curvature (3e-4 gives
# 3e-5 scaled error at 900 s). The drain enters the sump balances linearly, so its step can be large, which
# keeps the small 60-s drain response above the noise. Errors measured 1e-8..2e-6 against the 1e-4 limit.
FD_INPUT_STEP = np.array([0.01, 1e-4, 3e-5, 2e-2])


def _state_directions(lay: StateLayout) -> dict[str, np.ndarray]:
    """A handful of state perturbations (in mol), a few percent of the respective holdups scaled by 0.1."""
    def direction(entries: dict[int, float]) -> np.ndarray:
        e = np.zeros(lay.n_x)
        for i, v in entries.items():
            e[i] = v
        return e

    n = lay.n_stages
    return {
        "sump holdup": direction({lay.sump: 10.0}),
        "sump O2": direction({lay.sump + 1: 5.0}),
        "tray 6 holdup": direction({5: 0.2}),
        "tray 10 O2": direction({n + 9: 0.1}),
        "kettle holdup and O2": direction({lay.kettle: 5.0, lay.kettle + 1: 2.0}),
        "top tray Ar": direction({2 * n: 0.01}),
    }


@pytest.fixture(scope="module")
def linear_model(params, nominal):
    return linearise(params, *nominal)


@pytest.mark.parametrize("dt_s", [60.0, 900.0])
def test_discrete_input_response_matches_stepper(params, nominal, linear_model, dt_s):
    state, u0 = nominal
    model = linear_model.discretise(dt_s)
    stepper = Stepper(params, dt_s, rtol=1e-10, atol=1e-12)
    weights = 1.0 / np.abs(state.x)  # relative units, so the ≈0.1 mol top-tray holdups count too
    for i, name in enumerate(INPUT_NAMES):
        h = FD_INPUT_STEP[i]
        up, um = u0.copy(), u0.copy()
        up[i] += h
        um[i] -= h
        fd = (stepper.step(state, up).state.x - stepper.step(state, um).state.x) / (2 * h)
        assert relative_error(fd, model.b[:, i]) <= 1e-4, name
        assert relative_error(fd, model.b[:, i], weights) <= 1e-4, name


@pytest.mark.parametrize("dt_s", [60.0, 900.0])
def test_discrete_state_response_matches_stepper(params, nominal, linear_model, dt_s):
    state, u0 = nominal
    model = linear_model.discretise(dt_s)
    stepper = Stepper(params, dt_s, rtol=1e-10, atol=1e-12)
    weights = 1.0 / np.abs(state.x)
    for name, e in _state_directions(layout(params)).items():
        # The stepper re-solves the algebraics for the perturbed x, as the Schur-complement elimination assumes.
        plus = stepper.step(PlantState(state.x + e, state.z), u0).state.x
        minus = stepper.step(PlantState(state.x - e, state.z), u0).state.x
        fd = (plus - minus) / 2.0
        assert relative_error(fd, model.a @ e) <= 1e-4, name
        assert relative_error(fd, model.a @ e, weights) <= 1e-4, name


def test_discretised_offset_vanishes_at_steady_state(nominal, linear_model):
    # Production equals demand at the nominal point, so even the tank does not move; what is left is the
    # steady-state solve's residual (Newton abstol 1e-9 on the derivatives).
    model = linear_model.discretise(900.0)
    assert np.max(np.abs(model.offset) / (np.abs(nominal[0].x) + 1.0)) < 1e-7
    assert model.offset[-1] == pytest.approx(0.0, abs=1e-6)


def test_instantaneous_output_response_matches_finite_differences(params, nominal, linear_model):
    state, u0 = nominal
    d = linear_model.d
    for i, name in enumerate(INPUT_NAMES):
        h = FD_INPUT_STEP[i]
        up, um = u0.copy(), u0.copy()
        up[i] += h
        um[i] -= h
        fd = (output_vector(params, state, up) - output_vector(params, state, um)) / (2 * h)
        if np.linalg.norm(d[:, i]) == 0.0:
            # The drain acts on the outputs only through the sump holdup, i.e. not instantaneously.
            assert np.max(np.abs(fd)) <= 1e-6, name
        else:
            assert relative_error(fd, d[:, i]) <= 1e-4, name
    assert np.linalg.norm(d[:, INPUT_NAMES.index("f_drain_mol_s")]) == 0.0


def test_output_state_response_matches_finite_differences(params, nominal, linear_model):
    state, u0 = nominal
    for name, e in _state_directions(layout(params)).items():
        fd = (output_vector(params, PlantState(state.x + e, state.z), u0)
              - output_vector(params, PlantState(state.x - e, state.z), u0)) / 2.0
        predicted = linear_model.c @ e
        if np.linalg.norm(predicted) == 0.0:
            # Inner trays act on the outputs only through the dynamics, not instantaneously.
            assert np.max(np.abs(fd)) <= 1e-6, name
        else:
            assert relative_error(fd, predicted) <= 1e-4, name


# ------------------------------------------------------------------------------------- input validation


def _bad_values(params: PlantParameters) -> list[tuple[str, float]]:
    lower, upper = params.bounds.as_arrays()
    cases = []
    for name, lo, hi in zip(INPUT_NAMES, lower, upper, strict=True):
        span = hi - lo
        cases += [(name, math.nan), (name, math.inf), (name, -math.inf), (name, lo - 0.01 * span),
                  (name, hi + 0.01 * span)]
    return cases


@pytest.mark.parametrize(("name", "value"), _bad_values(PlantParameters()))
def test_bad_input_value_is_rejected_by_name(params, nominal, name, value):
    state, u0 = nominal
    u = u0.copy()
    u[INPUT_NAMES.index(name)] = value
    with pytest.raises(ValueError, match=rf"plant input {name}\b"):
        Stepper(params).step(state, u)


@pytest.mark.parametrize("shape", [(3,), (5,), (2, 4), (1, 4)])
def test_wrongly_shaped_inputs_are_rejected(params, nominal, shape):
    u = np.full(shape, 1.0)
    with pytest.raises(ValueError, match=r"shape \(4,\).*n_mac_mol_s.*f_drain_mol_s"):
        Stepper(params).step(nominal[0], u)


@pytest.mark.parametrize("dt_s", [0.0, -900.0, math.nan, math.inf])
def test_non_positive_step_length_is_rejected(params, dt_s):
    with pytest.raises(ValueError, match="dt_s"):
        Stepper(params, dt_s)


def _broken_states(params: PlantParameters, state: PlantState) -> dict[str, PlantState]:
    lay = layout(params)
    negative_tray = state.x.copy()
    negative_tray[3] = -50.0
    nan_state = state.x.copy()
    nan_state[lay.kettle] = math.nan
    return {"negative tray holdup": PlantState(negative_tray, state.z.copy()),
            "NaN kettle holdup": PlantState(nan_state, state.z.copy())}


@pytest.mark.parametrize(("case", "entry"), [("negative tray holdup", "M_tray4"), ("NaN kettle holdup", "M_kettle")])
def test_impossible_states_are_rejected_by_name(params, nominal, case, entry):
    state, u0 = nominal
    with pytest.raises(ValueError, match=entry):
        Stepper(params).step(_broken_states(params, state)[case], u0)


def test_integrator_failure_raises_plant_error_with_context(params, nominal):
    state, u0 = nominal
    lay = layout(params)
    dry = state.x.copy()
    # Trays emptied to 1 mol but keeping their O2 and Ar: mole fractions above one, no bubble point exists.
    dry[lay.tray_holdup()] = 1.0
    with pytest.raises(PlantError) as info:
        Stepper(params).step(PlantState(dry, state.z.copy()), u0)
    message = str(info.value)
    for name, value in zip(INPUT_NAMES, u0, strict=True):
        assert f"{name}={value:.6g}" in message
    for summary in ("M_sump=", "N_tank=", "smallest holdup M_tray", "P_top="):
        assert summary in message


# ---------------------------------------------------------------------------------------------- overview


@pytest.fixture(scope="module")
def overview(params):
    return plant_overview(params)


def test_overview_has_the_documented_structure(params, nominal, overview):
    assert set(overview) == {"nominal", "economic", "corners"}
    assert len(overview["corners"]) == 8
    assert set(overview["economic"]) == {"inputs", "outputs", "sump_holdup_mol"}
    for point in [overview["nominal"], overview["economic"], *overview["corners"]]:
        assert {"inputs", "outputs"} <= set(point)
        assert set(point["inputs"]) == {"n_mac_mol_s", "xi_tur", "xi_top", "f_drain_mol_s"}
        assert set(point["outputs"]) == {"impurity_ppm", "dt_irc_k", "p_top_bar", "t_top_k", "product_mol_s",
                                         "p_comp_w", "p_liq_w", "p_tur_w", "p_net_w"}
        assert all(isinstance(v, float) and math.isfinite(v) for v in point["outputs"].values())
        assert 0.0 <= point["inputs"]["f_drain_mol_s"] <= 2.0
    assert set(OVERVIEW_OUTPUTS) == set(overview["nominal"]["outputs"])
    np.testing.assert_allclose([overview["nominal"]["inputs"][n] for n in INPUT_NAMES], nominal[1])
    b = params.bounds
    corner_inputs = {(p["inputs"]["n_mac_mol_s"], p["inputs"]["xi_tur"], p["inputs"]["xi_top"])
                     for p in overview["corners"]}
    assert corner_inputs == set(itertools.product(b.n_mac_mol_s, b.xi_tur, b.xi_top))


def test_overview_corners_obey_the_specification_formulas(params, overview):
    """Each corner against the hand formulas of docs/plant.md with the spec's numbers (§4.2, §4.5, §4.6)."""
    r_gas, t_amb, p_amb, eta_mac = 8.314462618, 300.0, 1.013, 0.70  # §4.1, §4.5
    cp_air, t_tur_in, p_waste, eta_tur = 29.1, 150.0, 1.3, 0.85  # §4.1, §4.5
    w_liq, smoothing, demand = 20_000.0, 0.02, 18.24  # §4.5, §4.6, §4.9
    for point in overview["corners"]:
        u, out = point["inputs"], point["outputs"]
        n_mac, xi_tur, xi_top = u["n_mac_mol_s"], u["xi_tur"], u["xi_top"]
        product = (1.0 - xi_tur) * (1.0 - xi_top) * n_mac  # §4.2: exact at every instant
        assert out["product_mol_s"] == pytest.approx(product, rel=1e-12)
        p_mac = out["p_top_bar"] + 0.3
        assert out["p_comp_w"] == pytest.approx(n_mac * r_gas * t_amb * math.log(p_mac / p_amb) / eta_mac, rel=1e-9)
        expansion = 1.0 - (p_waste / p_mac) ** (r_gas / cp_air)
        assert out["p_tur_w"] == pytest.approx(xi_tur * n_mac * eta_tur * cp_air * t_tur_in * expansion,
                                               rel=1e-9, abs=1e-6)
        surplus = product - demand
        f_liq = 0.5 * (surplus + math.sqrt(surplus**2 + smoothing**2))  # smooth max(surplus, 0)
        assert out["p_liq_w"] == pytest.approx(w_liq * f_liq, rel=1e-9)
        assert out["p_net_w"] == pytest.approx(out["p_comp_w"] + out["p_liq_w"] - out["p_tur_w"], rel=1e-12)
        # A steady state: the balancing drain lies inside its box (§0.1).
        assert 0.0 <= u["f_drain_mol_s"] <= 2.0
    # The power range of the corners stated in §4.9: 212 kW to 509 kW, the latter corner over the impurity bound.
    by_inputs = {(p["inputs"]["n_mac_mol_s"], p["inputs"]["xi_tur"], p["inputs"]["xi_top"]): p["outputs"]
                 for p in overview["corners"]}
    cheapest, dearest = by_inputs[30.0, 0.1, 0.54], by_inputs[50.0, 0.0, 0.51]
    assert min(o["p_net_w"] for o in by_inputs.values()) == cheapest["p_net_w"] == pytest.approx(212e3, abs=0.5e3)
    assert max(o["p_net_w"] for o in by_inputs.values()) == dearest["p_net_w"] == pytest.approx(509e3, abs=0.5e3)
    assert dearest["impurity_ppm"] > 1500.0


def test_format_overview_lists_every_point_with_units(overview):
    text = format_overview(overview)
    lines = text.splitlines()
    for unit in ("mol/s", "ppm", "K", "bar", "kW"):
        assert unit in lines[1]
    rows = [line for line in lines if line.startswith(("nominal", "corner"))]
    assert len(rows) == 9 and rows[0].startswith("nominal")
    # The nominal row as docs/plant.md §4.9 tabulates it: the inputs, 618 ppm, 3.333 K, 18.24 mol/s, 295.5 kW.
    for figure in ("40.00", "0.050", "0.520", "618", "3.333", "18.24", "295.5"):
        assert figure in rows[0].split(), figure
    # The last column flags points outside the impurity bound (the 50 mol/s, xi_top 0.51 corner is one).
    points = [overview["nominal"], *overview["corners"]]
    flagged = [row.split()[-1] == "impurity" for row in rows]
    assert flagged == [p["outputs"]["impurity_ppm"] > 1500.0 for p in points]
    assert any(flagged)
