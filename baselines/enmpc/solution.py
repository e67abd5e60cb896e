"""What one eNMPC solve returns: the plan, its health, and the point to warm-start the next solve from."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from benchmark.plant import OUTPUT_NAMES

ENERGY_NAMES = ("e_comp_j", "e_liq_j", "e_tur_j", "e_net_j")
# Ipopt statuses whose point is accepted as a plan.
ACCEPTED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class WarmStart:
    """Primal (and optionally dual) point of the scaled NLP, with the block sizes needed to shift it."""

    w: np.ndarray
    lam_x: np.ndarray | None
    lam_g: np.ndarray | None
    n_intervals: int
    w_block: int
    g_block: int

    def shifted(self, k: int, with_duals: bool = True) -> WarmStart:
        """The point for the problem k intervals later: the first k interval blocks dropped."""
        if not 0 <= k < self.n_intervals:
            raise ValueError(f"cannot shift a {self.n_intervals}-interval solution by {k} intervals")
        keep_duals = with_duals and self.lam_x is not None and self.lam_g is not None
        return WarmStart(
            w=self.w[k * self.w_block :],
            lam_x=self.lam_x[k * self.w_block :] if keep_duals else None,
            lam_g=self.lam_g[k * self.g_block :] if keep_duals else None,
            n_intervals=self.n_intervals - k,
            w_block=self.w_block,
            g_block=self.g_block,
        )


@dataclass(frozen=True)
class EnmpcSolution:
    """One open-loop solve. Arrays are per control interval; states include the initial state (n + 1 rows)."""

    inputs: np.ndarray  # (n, 4), ordered as INPUT_NAMES
    states: np.ndarray  # (n + 1, n_x) at the interval boundaries
    algebraics: np.ndarray  # (n, n_z) at the interval ends
    outputs: np.ndarray  # (n, len(OUTPUT_NAMES)) at the interval ends
    energies_j: np.ndarray  # (n, 4) ordered as ENERGY_NAMES, by the collocation quadrature
    prices: np.ndarray  # (n,)
    predicted_cost: float  # Σ price · E_net [currency], without regularisation or penalty
    objective: float  # the NLP objective in currency (cost + regularisation + penalty)
    status: str
    iterations: int
    solve_time_s: float  # wall time of solve(), including the coarse pre-solve of a cold start
    ipopt_time_s: float  # Ipopt's own wall clock (solver.stats()["t_wall_total"]), coarse pre-solve included
    success: bool
    warm_start: WarmStart = field(repr=False)
    initial_guess: str = "steady"  # "warm" (given point), "coarse" (implicit-Euler solve) or "steady"
    coarse_iterations: int = 0  # Ipopt iterations of the coarse solve (included in solve_time_s, not iterations)

    def output(self, name: str) -> np.ndarray:
        return self.outputs[:, OUTPUT_NAMES.index(name)]
