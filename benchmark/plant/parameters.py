"""Every number of the plant model, with its source.

Source tags follow ``docs`` of the plant specification:
[SEED] Bloor, del Rio Chanona, Tsay, "Hierarchical RL-MPC for Demand Response Scheduling", arXiv 2502.13714;
[SRC: ...] a named public source; [CALC] computed for the specification with CoolProp 8.0.0 / scipy from the
stated assumptions; [EST] an engineering estimate chosen to make the reconstruction self-consistent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

COMPONENTS = ("N2", "O2", "Ar")


@dataclass(frozen=True)
class InputBounds:
    """Bounds of the four manipulated inputs [SEED, Table 2]."""

    n_mac_mol_s: tuple[float, float] = (30.0, 50.0)
    xi_tur: tuple[float, float] = (0.0, 0.1)
    xi_top: tuple[float, float] = (0.51, 0.54)
    f_drain_mol_s: tuple[float, float] = (0.0, 2.0)

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        rows = (self.n_mac_mol_s, self.xi_tur, self.xi_top, self.f_drain_mol_s)
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


@dataclass(frozen=True)
class PlantParameters:
    """Frozen parameter set of the nitrogen ASU (docs/plant.md §0, §0.1 and §4)."""

    # --- components and thermodynamics (N2, O2, Ar) ---
    # Dry-air feed composition [SRC: standard dry air, docs/plant.md §3 stream 1].
    z_air: tuple[float, float, float] = (0.7812, 0.2096, 0.0092)
    # Antoine log10(Psat/bar) = A - B/(T + C), T in K [CALC: CoolProp fits, docs/plant.md §4.1, pinned in §0.1].
    antoine_a: tuple[float, float, float] = (3.9024, 3.8594, 3.8926)
    antoine_b: tuple[float, float, float] = (298.896, 326.298, 331.123)
    antoine_c: tuple[float, float, float] = (-0.681, -5.526, -2.109)
    # Critical temperatures for Watson scaling [SRC: NIST WebBook].
    t_crit_k: tuple[float, float, float] = (126.19, 154.58, 150.69)
    # Latent heat at the normal boiling point [CALC: CoolProp, docs/plant.md §4.1 table, 1.013 bar].
    dh_vap_ref_j_mol: tuple[float, float, float] = (5580.0, 6818.0, 6437.0)
    t_vap_ref_k: tuple[float, float, float] = (77.35, 90.19, 87.30)
    # Watson exponents [EST, docs/plant.md §0.1].
    watson_exponent: tuple[float, float, float] = (0.34, 0.32, 0.32)
    # Saturated-liquid molar densities at 1.013 / 4 / 7 bar and the matching saturation temperatures
    # [CALC: CoolProp, docs/plant.md §4.1]; a quadratic in T through the three points (docs/plant.md §0.1).
    rho_liq_points_mol_m3: tuple[tuple[float, float, float], ...] = (
        (28775.0, 26366.0, 24928.0),
        (35663.0, 33118.0, 31655.0),
        (34931.0, 32416.0, 30962.0),
    )
    rho_liq_points_t_k: tuple[tuple[float, float, float], ...] = (
        (77.35, 91.23, 98.49),
        (90.19, 105.73, 113.80),
        (87.30, 102.74, 110.78),
    )
    # Liquid heat capacity near 100 K [EST from CALC range 55-65 J/mol/K, docs/plant.md §0.1].
    cp_liq_j_mol_k: float = 58.0
    # Ideal-gas heat capacity of air at 300 K [CALC, docs/plant.md §4.1].
    cp_air_j_mol_k: float = 29.1
    r_gas_j_mol_k: float = 8.314462618

    # --- column ---
    n_stages: int = 18  # equilibrium stages, 1 = top [EST, docs/plant.md §4.2 and §4.10]
    dp_column_bar: float = 0.1  # linear tray pressure drop over the column [EST, docs/plant.md §0.1]
    column_diameter_m: float = 0.46  # [EST, docs/plant.md §4.2]
    active_area_fraction: float = 0.8  # A_a = 0.8 A [EST, docs/plant.md §4.2]
    weir_length_m: float = 0.34  # [EST, docs/plant.md §4.2]
    weir_height_m: float = 0.05  # [EST, docs/plant.md §4.2]
    francis_coefficient: float = 1.84  # Francis weir formula, SI units [SRC: standard weir hydraulics]
    # Kettle below the bottom stage, liquid drawn by a level loop B = M_K / tau_K [EST, docs/plant.md §0.1].
    kettle_time_constant_s: float = 150.0

    # --- integrated reboiler/condenser (IRC) ---
    ua_irc_ref_w_k: float = 26_700.0  # at sump holdup M_S0 [CALC: ΔT 3.5 K at 40 mol/s, docs/plant.md §4.3]
    sump_ref_holdup_mol: float = 10_000.0  # M_S0 [EST, docs/plant.md §0.1]
    ua_holdup_exponent: float = 1.0  # UA = UA0 (M_S/M_S0)^beta, wetted-area law [EST, docs/plant.md §0.1]
    p_low_bar: float = 3.3  # boiling-side pressure, set by the waste back-pressure [EST, docs/plant.md §4.3]
    # Cold-box heat in-leak to the sump [EST, tuned so the nominal drain is ≈1 mol/s, docs/plant.md §0.1].
    q_leak_w: float = 3_800.0

    # --- machines ---
    p_ambient_bar: float = 1.013  # compressor suction [EST, docs/plant.md §4.5]
    t_ambient_k: float = 300.0  # compressor suction temperature [EST, docs/plant.md §4.5]
    dp_feed_bar: float = 0.3  # p_MAC = P_top + 0.3 bar [EST, docs/plant.md §0.1]
    eta_mac_isothermal: float = 0.70  # [EST, docs/plant.md §4.5]
    t_turbine_in_k: float = 150.0  # turbine take-off between PHX1 and PHX2 [EST, docs/plant.md §3]
    p_turbine_out_bar: float = 1.3  # waste pressure [EST, docs/plant.md §3]
    eta_turbine: float = 0.85  # [EST, docs/plant.md §4.5]
    # Specific liquefier work: minimum work 8.9 kJ/mol [CALC] over a 2nd-law efficiency 0.45 [EST].
    w_liq_j_mol: float = 20_000.0
    # Smoothing width of max(0, surplus) in the liquefaction logic [EST]: keeps the model twice
    # differentiable for Ipopt and the linearisation while changing P_liq by < 0.2 kW at product = demand.
    liquefaction_smoothing_mol_s: float = 0.02

    # --- demand and storage ---
    demand_mol_s: float = 18.24  # nominal product at 40 mol/s, xi_tur 0.05, xi_top 0.52 [CALC, docs/plant.md §4.9]
    tank_initial_mol: float = 1_728_000.0  # [SEED]

    bounds: InputBounds = field(default_factory=InputBounds)

    # Integrator tolerances: top-tray component holdups are ≈0.1 mol, hence the tight atol [EST, docs/plant.md §0.1].
    integrator_rtol: float = 1e-6
    integrator_atol: float = 1e-8

    @property
    def column_active_area_m2(self) -> float:
        return self.active_area_fraction * np.pi / 4.0 * self.column_diameter_m**2


NOMINAL_INPUTS = {"n_mac_mol_s": 40.0, "xi_tur": 0.05, "xi_top": 0.52, "f_drain_mol_s": 1.0}
INPUT_NAMES = ("n_mac_mol_s", "xi_tur", "xi_top", "f_drain_mol_s")
