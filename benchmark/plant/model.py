"""The nitrogen ASU as one symbolic, semi-explicit index-1 DAE (docs/plant.md §0.1 and §4).

Differential states (61): per tray j = 1..N (1 = top) the total holdup M_j and the O2 and Ar holdups; the kettle
and the IRC sump likewise; the product tank. Algebraic states (21): tray temperatures (bubble points), the kettle
and sump bubble temperatures, and the top pressure, which floats so that the IRC duty UA·ΔT equals the condensing
duty of the reflux. Vapour flows follow constant molar overflow; liquid flows follow the Francis weir.

Everything downstream (stepper, steady state, linearisation, eNMPC) calls the CasADi functions built here, so
there is exactly one copy of the equations.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca

from benchmark.plant import thermo
from benchmark.plant.parameters import INPUT_NAMES, PlantParameters

OUTPUT_NAMES = (
    "impurity_ppm",
    "dt_irc_k",
    "n_tank_mol",
    "f_tank_mol_s",
    "product_mol_s",
    "p_comp_w",
    "p_liq_w",
    "p_tur_w",
    "p_net_w",
    "p_top_bar",
    "t_top_k",
    "xi_liq",
    "sump_holdup_mol",
    "f_liq_mol_s",
    "f_evap_mol_s",
)
# Integrated over a control interval by the stepper: energies [J] and the flows that cross the cold-box
# boundary [mol], per component, for the mole balances.
QUADRATURE_NAMES = (
    "e_comp_j",
    "e_liq_j",
    "e_tur_j",
    "e_net_j",
    *(f"feed_{c}_mol" for c in ("n2", "o2", "ar")),
    *(f"waste_{c}_mol" for c in ("n2", "o2", "ar")),
    *(f"drain_{c}_mol" for c in ("n2", "o2", "ar")),
    *(f"product_{c}_mol" for c in ("n2", "o2", "ar")),
    "demand_mol",
)
PARAMETER_NAMES = ("demand_mol_s",)


@dataclass(frozen=True)
class StateLayout:
    """Index map of the differential and algebraic state vectors."""

    n_stages: int

    @property
    def n_x(self) -> int:
        return 3 * self.n_stages + 7

    @property
    def n_z(self) -> int:
        return self.n_stages + 3

    def tray_holdup(self) -> slice:
        return slice(0, self.n_stages)

    def tray_o2(self) -> slice:
        return slice(self.n_stages, 2 * self.n_stages)

    def tray_ar(self) -> slice:
        return slice(2 * self.n_stages, 3 * self.n_stages)

    @property
    def kettle(self) -> int:
        """Index of the kettle total holdup; O2 and Ar follow."""
        return 3 * self.n_stages

    @property
    def sump(self) -> int:
        """Index of the sump total holdup; O2 and Ar follow."""
        return 3 * self.n_stages + 3

    @property
    def tank(self) -> int:
        return 3 * self.n_stages + 6

    @property
    def t_kettle(self) -> int:
        return self.n_stages

    @property
    def t_sump(self) -> int:
        return self.n_stages + 1

    @property
    def p_top(self) -> int:
        return self.n_stages + 2

    def state_names(self) -> tuple[str, ...]:
        trays = range(1, self.n_stages + 1)
        return (
            *(f"M_tray{j}" for j in trays),
            *(f"mO2_tray{j}" for j in trays),
            *(f"mAr_tray{j}" for j in trays),
            "M_kettle",
            "mO2_kettle",
            "mAr_kettle",
            "M_sump",
            "mO2_sump",
            "mAr_sump",
            "N_tank",
        )


@dataclass(frozen=True)
class PlantFunctions:
    """The plant as named CasADi functions of (x, z, u, p)."""

    layout: StateLayout
    dae: ca.Function  # (x, z, u, p) -> (ode, alg)
    outputs: ca.Function  # (x, z, u, p) -> y, ordered as OUTPUT_NAMES
    quadrature: ca.Function  # (x, z, u, p) -> integrands, ordered as QUADRATURE_NAMES


def _fractions(total, o2, ar):
    x_o2 = o2 / total
    x_ar = ar / total
    return [1.0 - x_o2 - x_ar, x_o2, x_ar]


def _bubble_residual_bar(params: PlantParameters, fractions, temperature_k, pressure_bar):
    return sum(fractions[i] * thermo.vapour_pressure_bar(params, i, temperature_k) for i in range(3)) - pressure_bar


def _equilibrium_vapour(params: PlantParameters, fractions, temperature_k, pressure_bar):
    return [fractions[i] * thermo.vapour_pressure_bar(params, i, temperature_k) / pressure_bar for i in range(3)]


def _weir_flow_mol_s(params: PlantParameters, holdup, fractions, temperature_k):
    rho = thermo.mixture_liquid_density_mol_m3(params, fractions, temperature_k)
    crest_m = holdup / (rho * params.column_active_area_m2) - params.weir_height_m
    # Guard: below the weir crest nothing flows (docs/plant.md §0.1).
    return rho * params.francis_coefficient * params.weir_length_m * ca.fmax(crest_m, 0.0) ** 1.5


def _equations(params: PlantParameters, x, z, u, p):
    """Return (ode, alg, outputs, quadrature integrands) as lists of SX expressions."""
    lay = StateLayout(params.n_stages)
    n = params.n_stages
    n_mac, xi_tur, xi_top, f_drain = (u[i] for i in range(4))
    demand = p[0]
    p_top = z[lay.p_top]
    temps = [z[j] for j in range(n)]
    t_kettle, t_sump = z[lay.t_kettle], z[lay.t_sump]

    vapour = (1.0 - xi_tur) * n_mac  # column feed = vapour on every tray (CMO, saturated-vapour feed)
    reflux = xi_top * vapour
    product = vapour - reflux

    pressures = [p_top + params.dp_column_bar * j / (n - 1) for j in range(n)]
    holdups = [x[lay.tray_holdup()][j] for j in range(n)]
    fracs = [_fractions(holdups[j], x[lay.tray_o2()][j], x[lay.tray_ar()][j]) for j in range(n)]
    ys = [_equilibrium_vapour(params, fracs[j], temps[j], pressures[j]) for j in range(n)]
    liquid = [_weir_flow_mol_s(params, holdups[j], fracs[j], temps[j]) for j in range(n)]

    ode_holdup, ode_o2, ode_ar = [], [], []
    for j in range(n):
        l_in = reflux if j == 0 else liquid[j - 1]
        x_in = ys[0] if j == 0 else fracs[j - 1]  # total condenser: reflux has the top-vapour composition
        y_below = params.z_air if j == n - 1 else ys[j + 1]
        ode_holdup.append(l_in - liquid[j])
        comp = [l_in * x_in[i] - liquid[j] * fracs[j][i] + vapour * (y_below[i] - ys[j][i]) for i in (1, 2)]
        ode_o2.append(comp[0])
        ode_ar.append(comp[1])

    k = lay.kettle
    m_kettle = x[k]
    x_kettle = _fractions(m_kettle, x[k + 1], x[k + 2])
    bottoms = m_kettle / params.kettle_time_constant_s
    ode_kettle = [liquid[-1] - bottoms] + [liquid[-1] * fracs[-1][i] - bottoms * x_kettle[i] for i in (1, 2)]

    s = lay.sump
    m_sump = x[s]
    x_sump = _fractions(m_sump, x[s + 1], x[s + 2])
    y_sump = _equilibrium_vapour(params, x_sump, t_sump, params.p_low_bar)
    ua = params.ua_irc_ref_w_k * (m_sump / params.sump_ref_holdup_mol) ** params.ua_holdup_exponent
    t_top = temps[0]
    dt_irc = t_top - t_sump
    q_irc = reflux * thermo.latent_heat_j_mol(params, 0, t_top)
    dh_boil = sum(y_sump[i] * thermo.latent_heat_j_mol(params, i, t_sump) for i in range(3))
    # Throttled kettle liquid enters the sump at T_kettle; its sensible heat above T_sump boils off as flash.
    flash_heat = bottoms * params.cp_liq_j_mol_k * (t_kettle - t_sump)
    waste = (q_irc + params.q_leak_w + flash_heat) / dh_boil
    ode_sump = [bottoms - waste - f_drain] + [
        bottoms * x_kettle[i] - waste * y_sump[i] - f_drain * x_sump[i] for i in (1, 2)
    ]

    surplus = product - demand
    f_liq = thermo.smooth_positive_part(surplus, params.liquefaction_smoothing_mol_s)
    f_evap = f_liq - surplus
    ode_tank = [f_liq - f_evap]

    alg = [_bubble_residual_bar(params, fracs[j], temps[j], pressures[j]) for j in range(n)]
    alg.append(_bubble_residual_bar(params, x_kettle, t_kettle, p_top + params.dp_column_bar))
    alg.append(_bubble_residual_bar(params, x_sump, t_sump, params.p_low_bar))
    # IRC closure written in kelvin: ∂g/∂z stays well conditioned (docs/plant.md §0.1).
    alg.append(dt_irc - q_irc / ua)

    p_mac = p_top + params.dp_feed_bar
    p_comp = n_mac * params.r_gas_j_mol_k * params.t_ambient_k * ca.log(p_mac / params.p_ambient_bar)
    p_comp = p_comp / params.eta_mac_isothermal
    expansion = 1.0 - (params.p_turbine_out_bar / p_mac) ** (params.r_gas_j_mol_k / params.cp_air_j_mol_k)
    p_tur = xi_tur * n_mac * params.eta_turbine * params.cp_air_j_mol_k * params.t_turbine_in_k * expansion
    p_liq = params.w_liq_j_mol * f_liq
    p_net = p_comp + p_liq - p_tur

    outputs = [
        1e6 * (ys[0][1] + ys[0][2]),
        dt_irc,
        x[lay.tank],
        ode_tank[0],
        product,
        p_comp,
        p_liq,
        p_tur,
        p_net,
        p_top,
        t_top,
        f_liq / product,
        m_sump,
        f_liq,
        f_evap,
    ]
    quad = [
        p_comp,
        p_liq,
        p_tur,
        p_net,
        *(vapour * params.z_air[i] for i in range(3)),
        *(waste * y_sump[i] for i in range(3)),
        *(f_drain * x_sump[i] for i in range(3)),
        *(product * ys[0][i] for i in range(3)),
        demand,
    ]
    ode = ode_holdup + ode_o2 + ode_ar + ode_kettle + ode_sump + ode_tank
    return ode, alg, outputs, quad


@cache
def plant_functions(params: PlantParameters) -> PlantFunctions:
    """Build the symbolic plant once per parameter set."""
    lay = StateLayout(params.n_stages)
    x = ca.SX.sym("x", lay.n_x)
    z = ca.SX.sym("z", lay.n_z)
    u = ca.SX.sym("u", len(INPUT_NAMES))
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    ode, alg, outputs, quad = _equations(params, x, z, u, p)
    args, names = [x, z, u, p], ["x", "z", "u", "p"]
    return PlantFunctions(
        layout=lay,
        dae=ca.Function("dae", args, [ca.vertcat(*ode), ca.vertcat(*alg)], names, ["ode", "alg"]),
        outputs=ca.Function("outputs", args, [ca.vertcat(*outputs)], names, ["y"]),
        quadrature=ca.Function("quadrature", args, [ca.vertcat(*quad)], names, ["q"]),
    )
