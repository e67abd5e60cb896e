"""The scale-bridging model: closed-loop production dynamics and static maps, evaluable in numpy and Pyomo."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pyomo.environ as pyo

from benchmark.units import CONTROL_INTERVAL_S


def hinge(x, centre: float, width: float):
    """Smooth max(0, x - centre); works on floats, arrays and Pyomo expressions.

    The formula of ``benchmark.plant.thermo.smooth_positive_part`` (the plant's liquefaction corner), written
    again because that one is CasADi's ``ca.sqrt``: it turns an array into a casadi.DM and refuses a Pyomo
    expression, and the SBM needs both (numpy for the fit, Pyomo for the schedule).
    """
    s = x - centre
    root = np.sqrt(s * s + width * width) if isinstance(s, float | np.ndarray) else pyo.sqrt(s * s + width**2)
    return 0.5 * (s + root)


def _poly(coeffs, x):
    """Σ c_i x^i (Horner form: short expressions for Pyomo too)."""
    result = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        result = result * x + c
    return result


@dataclass(frozen=True)
class SbmModel:
    """Closed-loop production dynamics and static maps identified from LMPC + plant.

    Dynamics (k = interval): p_k = Σ_i a_i p_{k-1-i} + Σ_j b_j sp_{k-j} + c.
    Maps: P_net [W] = Σ_i power_i p^i + power_hinge · hinge(p - demand, hinge_width); log(impurity ppm) =
    Σ_i imp_i p^i; dT_IRC [K] = Σ_i dt_i p^i. ``hinge_width_mol_s`` is the plant's liquefaction smoothing width
    (the map has the plant's corner). ``fit`` holds the fit statistics (R², RMS residuals, time constants).
    """

    demand_mol_s: float
    production_range: tuple[float, float]
    a: tuple[float, ...]
    b: tuple[float, ...]
    c: float
    power: tuple[float, ...]
    power_hinge: float
    hinge_width_mol_s: float
    log_impurity: tuple[float, ...]
    dt_irc: tuple[float, ...]
    fit: Mapping[str, float] = field(default_factory=dict)

    @property
    def order(self) -> int:
        return len(self.a)

    def time_constants_s(self) -> tuple[float, ...]:
        """Continuous time constants of the production dynamics' poles (0 for a pole at or below zero)."""
        poles = np.roots(np.concatenate([[1.0], -np.asarray(self.a)]))
        return tuple(
            float(-CONTROL_INTERVAL_S / np.log(abs(z))) if 0.0 < abs(z) < 1.0 else 0.0 for z in poles
        )

    def power_w(self, production):
        return (_poly(self.power, production)
                + self.power_hinge * hinge(production, self.demand_mol_s, self.hinge_width_mol_s))

    def impurity_ppm(self, production):
        return np.exp(_poly(self.log_impurity, np.asarray(production, dtype=float)))

    def simulate(self, setpoints, production_history, setpoint_history) -> np.ndarray:
        """Production over the setpoints; histories are most recent last (p_{-1}, ... and sp_{-1}, ...)."""
        p = list(np.asarray(production_history, dtype=float))
        sp_all = list(np.asarray(setpoint_history, dtype=float)) + list(np.asarray(setpoints, dtype=float))
        n_hist = len(setpoint_history)
        out = []
        for k in range(len(setpoints)):
            j = n_hist + k
            value = self.c + sum(a * p[-1 - i] for i, a in enumerate(self.a))
            value += sum(b * sp_all[j - i] for i, b in enumerate(self.b))
            p.append(value)
            out.append(value)
        return np.array(out)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fit"] = dict(self.fit)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SbmModel:
        tuples = ("production_range", "a", "b", "power", "log_impurity", "dt_irc")
        values = {k: tuple(v) if k in tuples else v for k, v in d.items()}
        return cls(**values)
