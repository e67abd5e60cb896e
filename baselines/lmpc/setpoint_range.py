"""The product setpoints the LMPC may be given: steady states at the corners of the input box."""

from __future__ import annotations

from functools import cache

import scipy.optimize

from baselines.lmpc.model import output_limits
from benchmark.plant import PlantParameters, evaluate_outputs, steady_state

# Impurity back-off of the product range's upper end: its steady state keeps 10 % below the 1500 ppm bound,
# room for the transients of a setpoint step and for linearisation error.
RANGE_IMPURITY_FRACTION = 0.9
# Tolerance on the high end's reflux fraction: tighter than the 30 bisections it replaced (0.03 / 2**30 ≈ 3e-11).
XI_TOP_TOL = 1e-12


@cache
def product_range(params: PlantParameters) -> tuple[float, float]:
    """Product flow [mol/s] the setpoint may span: steady states at the corners of the input box.

    Low end: least air, most turbine flow, most reflux (30 mol/s, 0.1, 0.54). High end: most air, no turbine
    flow and the smallest reflux fraction whose steady-state impurity stays at RANGE_IMPURITY_FRACTION of the
    bound (xi_top = 0.51 alone would exceed 1500 ppm). Both ends are checked against the Table-1 dT_IRC band.
    """
    lower, upper = params.bounds.as_arrays()
    limits = output_limits()
    imp_cap = RANGE_IMPURITY_FRACTION * limits["impurity_ppm"][1]

    def outputs(n_mac: float, xi_tur: float, xi_top: float) -> dict[str, float]:
        state, u = steady_state(params, n_mac, xi_tur, xi_top)
        return evaluate_outputs(params, state, u)

    lo_y = outputs(lower[0], upper[1], upper[2])

    def excess_ppm(xi_top: float) -> float:
        return outputs(upper[0], lower[1], xi_top)["impurity_ppm"] - imp_cap

    hi_top = upper[2]
    if excess_ppm(lower[2]) <= 0.0:
        hi_top = lower[2]
    elif excess_ppm(upper[2]) < 0.0:  # impurity falls with xi_top: the cap is crossed inside the box
        hi_top = scipy.optimize.brentq(excess_ppm, lower[2], upper[2], xtol=XI_TOP_TOL)
    hi_y = outputs(upper[0], lower[1], hi_top)
    dt_lo, dt_hi = limits["dt_irc_k"]
    for name, y in (("low", lo_y), ("high", hi_y)):
        if not (dt_lo <= y["dt_irc_k"] <= dt_hi and y["impurity_ppm"] <= limits["impurity_ppm"][1]):
            raise ValueError(
                f"the {name} end of the product range violates Table 1 at steady state (dT_IRC "
                f"{y['dt_irc_k']:.3f} K, impurity {y['impurity_ppm']:.0f} ppm): these plant parameters "
                "need a narrower input box"
            )
    return float(lo_y["product_mol_s"]), float(hi_y["product_mol_s"])


def check_setpoint(value: float, params: PlantParameters) -> None:
    """ValueError if ``value`` lies outside ``product_range(params)``."""
    lo, hi = product_range(params)
    if not lo - 1e-9 <= value <= hi + 1e-9:
        raise ValueError(
            f"product setpoint {value:g} mol/s is outside the feasible range [{lo:.3f}, {hi:.3f}] mol/s"
        )
