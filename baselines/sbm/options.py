"""SBM scheduler options, every default with its reason."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from baselines.lmpc import LmpcOptions, options_with_lmpc
from benchmark.units import STEPS_PER_DAY


@dataclass(frozen=True)
class SbmOptions:
    """Scheduler configuration; every default with its reason.

    replan_every: 4 intervals (hourly re-planning on a shrinking horizon from the measured tank).
    ramp_mol_s: 3 mol/s per interval, the largest setpoint move: the LMPC's first-interval error grows with
    the square of the move (0.03 mol/s at 3 mol/s, 0.8 mol/s at 12); the whole range is still crossed in 1 h.
    terminal_weight: 0.1 currency per mol of terminal tank deviation; far above the marginal value of stored
    product (≈36 kJ/mol · price ≈ 0.004 currency/mol at 400 /MWh), so the soft terminal constraint is exact.
    move_weight: 1e-4 currency per (mol/s)² of setpoint move: breaks ties in flat price stretches without
    moving the economic optimum.
    terminal_sump_steps, terminal_sump_tol_mol: the column sump is an integrator the LMPC moves with the
    setpoint (below ≈16.8 mol/s the economic targets need a lower holdup, down to ≈11 700 mol), so a day that
    ends at low production ends with its sump spent. The last ``terminal_sump_steps`` setpoints (default 8:
    the sump refills from its lowest target in ≈2 h) are kept where the economic sump is within
    ``terminal_sump_tol_mol`` (default 250 mol, 2.5 % of the sump band) of the day-start holdup; 0 turns the
    condition off. Applies where the LMPC tracks economic targets (at the nominal operating point the sump
    target is constant).
    ipopt_tol, ipopt_max_iter: Ipopt tolerance and iteration limit.
    cache_dir: where the identified SBM is stored ("" = $ASU_BENCH_CACHE, else cache/ beside the result store,
    else results/cache).
    lmpc: options of the tracking LMPC (a mapping of LmpcOptions fields).
    """

    replan_every: int = 4
    ramp_mol_s: float = 3.0
    terminal_weight: float = 0.1
    move_weight: float = 1e-4
    terminal_sump_steps: int = 8
    terminal_sump_tol_mol: float = 250.0
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 1000
    cache_dir: str = ""
    lmpc: LmpcOptions = field(default_factory=LmpcOptions)

    def __post_init__(self) -> None:
        if not (isinstance(self.replan_every, int) and self.replan_every >= 1):
            raise ValueError(f"SBM replan_every must be an integer >= 1, got {self.replan_every!r}")
        if not self.ramp_mol_s > 0:
            raise ValueError(f"SBM ramp_mol_s must be > 0, got {self.ramp_mol_s!r}")
        if not (self.terminal_weight > 0 and self.move_weight >= 0):
            raise ValueError("SBM terminal_weight must be > 0 and move_weight >= 0")
        if not (isinstance(self.terminal_sump_steps, int) and 0 <= self.terminal_sump_steps <= STEPS_PER_DAY):
            raise ValueError(f"SBM terminal_sump_steps must be an integer in [0, {STEPS_PER_DAY}], "
                             f"got {self.terminal_sump_steps!r}")
        if not self.terminal_sump_tol_mol > 0:
            raise ValueError(f"SBM terminal_sump_tol_mol must be > 0, got {self.terminal_sump_tol_mol!r}")
        if not (self.ipopt_tol > 0 and self.ipopt_max_iter >= 1):
            raise ValueError("SBM ipopt_tol must be > 0 and ipopt_max_iter >= 1")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> SbmOptions:
        """Build from an options dict; the ``lmpc`` sub-mapping becomes LmpcOptions (checked as such) first."""
        return options_with_lmpc(cls, options, "SBM")
