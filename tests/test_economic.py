"""The economic operating point as a specification: cheapest feasible steady state, targets that are steady."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from benchmark.constraints import PATH_CONSTRAINTS
from benchmark.plant import (
    PlantError,
    PlantParameters,
    economic_steady_state,
    evaluate_outputs,
    plant_functions,
    steady_state,
    target_calculator,
)

PARAMS = PlantParameters()
DEMAND = PARAMS.demand_mol_s


def _feasible(outputs: dict[str, float]) -> bool:
    return all(c.violation(outputs[c.output]) == 0.0 for c in PATH_CONSTRAINTS)


def test_economic_point_meets_every_constraint_and_produces_demand():
    point = economic_steady_state(PARAMS)
    assert point.outputs["product_mol_s"] == pytest.approx(DEMAND, abs=1e-8)
    assert _feasible(point.outputs)
    lower, upper = PARAMS.bounds.as_arrays()
    assert np.all(point.inputs >= lower) and np.all(point.inputs <= upper)


def test_economic_point_beats_a_dense_grid_of_the_input_box():
    """Every steady state at demand on a 21 x 11 grid of (air, turbine split), reflux set by the product balance
    and the sump at M_S0 (the Newton steady state), that meets the path constraints costs at least as much."""
    best = economic_steady_state(PARAMS).p_net_w
    lo_top, hi_top = PARAMS.bounds.xi_top
    grid = []
    for n_mac, xi_tur in itertools.product(np.linspace(30.0, 50.0, 21), np.linspace(0.0, 0.1, 11)):
        xi_top = 1.0 - DEMAND / ((1.0 - xi_tur) * n_mac)
        if not lo_top <= xi_top <= hi_top:
            continue
        try:
            state, inputs = steady_state(PARAMS, n_mac, xi_tur, xi_top)
        except PlantError:
            continue
        outputs = evaluate_outputs(PARAMS, state, inputs)
        if _feasible(outputs):
            grid.append(outputs["p_net_w"])
    assert len(grid) >= 20, "the grid should hold many feasible points"
    assert best <= min(grid)
    # The nominal point is among the candidates and is clearly worse (≈ 9 % at the seed's numbers).
    nominal = evaluate_outputs(PARAMS, *steady_state(PARAMS))["p_net_w"]
    assert best < 0.95 * nominal


def test_a_fuller_sump_is_cheaper_so_the_reference_uses_it():
    """The IRC's UA grows with the sump holdup: the economic point sits at the sump band's upper back-off."""
    point = economic_steady_state(PARAMS)
    sump = next(c for c in PATH_CONSTRAINTS if c.name == "sump")
    assert point.sump_holdup_mol == pytest.approx(sump.upper - 0.05 * (sump.upper - sump.lower), rel=1e-6)


@pytest.mark.parametrize("production", [12.5, 15.0, 18.24, 21.0, 24.0])
def test_target_points_are_steady_states(production):
    point = target_calculator(PARAMS).point(production)
    fn = plant_functions(PARAMS)
    lay = fn.layout
    ode, alg = fn.dae(point.state.x, point.state.z, point.inputs, DEMAND)
    ode = np.delete(np.asarray(ode).ravel(), lay.tank)  # the tank integrates production - demand by design
    scale = np.maximum(np.abs(np.delete(point.state.x, lay.tank)), 1.0)
    assert np.max(np.abs(ode) / scale) <= 1e-8
    assert np.max(np.abs(np.asarray(alg))) <= 1e-8
    assert point.outputs["product_mol_s"] == pytest.approx(production, abs=1e-8)
    assert _feasible(point.outputs)


def test_target_calculator_interpolates_between_exact_points():
    calc = target_calculator(PARAMS)
    mid = 0.5 * (calc.point(20.0).inputs + calc.point(20.1).inputs)
    np.testing.assert_allclose(calc.inputs(20.05), mid, rtol=1e-12)
    # Interpolated targets are close to the exact point in between (the map is smooth away from demand).
    exact = calc.point(20.05)
    assert abs(calc.outputs(20.05)["p_net_w"] - exact.p_net_w) < 1e-3 * exact.p_net_w


def test_marginal_energies_of_the_tank_are_the_plant_slopes_below_and_above_demand():
    """Above demand each extra mol/s is liquefied (w_liq = 20 kJ/mol) on top of the column's own marginal; below
    demand not making a mol saves the column's marginal alone."""
    calc = target_calculator(PARAMS)
    below, above = calc.marginal_energies_j_per_mol()
    ref = economic_steady_state(PARAMS)
    assert below == pytest.approx((ref.p_net_w - calc.point(DEMAND - 0.5).p_net_w) / 0.5, rel=1e-6)
    assert above == pytest.approx((calc.point(DEMAND + 0.5).p_net_w - ref.p_net_w) / 0.5, rel=1e-6)
    assert PARAMS.w_liq_j_mol < above < PARAMS.w_liq_j_mol + 2.0 * below
    assert above == pytest.approx(PARAMS.w_liq_j_mol + below, rel=0.25)


def test_production_outside_the_plant_range_is_a_clear_error():
    with pytest.raises(PlantError, match="economic steady state at production 40"):
        economic_steady_state(PARAMS, 40.0)
