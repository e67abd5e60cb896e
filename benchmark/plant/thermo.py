"""Pure-component property correlations, written once for floats and CasADi symbols alike."""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from benchmark.plant.parameters import PlantParameters


def vapour_pressure_bar(params: PlantParameters, component: int, temperature_k):
    """Antoine vapour pressure: log10(Psat/bar) = A - B/(T + C)."""
    a, b, c = params.antoine_a[component], params.antoine_b[component], params.antoine_c[component]
    return 10.0 ** (a - b / (temperature_k + c))


def latent_heat_j_mol(params: PlantParameters, component: int, temperature_k):
    """Watson-scaled heat of vaporisation from the normal-boiling-point value."""
    t_c = params.t_crit_k[component]
    ratio = (t_c - temperature_k) / (t_c - params.t_vap_ref_k[component])
    return params.dh_vap_ref_j_mol[component] * ratio ** params.watson_exponent[component]


@cache
def _density_coefficients(params: PlantParameters) -> tuple[tuple[float, float, float], ...]:
    # The quadratic through the three tabulated saturation points is exact (three points, three coefficients).
    return tuple(
        tuple(float(c) for c in np.polyfit(t, rho, 2))
        for t, rho in zip(params.rho_liq_points_t_k, params.rho_liq_points_mol_m3, strict=True)
    )


def liquid_density_mol_m3(params: PlantParameters, component: int, temperature_k):
    c2, c1, c0 = _density_coefficients(params)[component]
    return (c2 * temperature_k + c1) * temperature_k + c0


def mixture_liquid_density_mol_m3(params: PlantParameters, fractions, temperature_k):
    """Ideal-mixture molar density: 1/rho = sum_i x_i / rho_i."""
    specific_volume = sum(
        fractions[i] / liquid_density_mol_m3(params, i, temperature_k) for i in range(len(fractions))
    )
    return 1.0 / specific_volume


def smooth_positive_part(value, width: float):
    """max(0, value) with a hyperbolic corner of the given width; smooth(v) - smooth(-v) = v exactly."""
    return 0.5 * (value + ca.sqrt(value * value + width * width))
