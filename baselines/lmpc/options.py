"""LMPC options: the QP's horizon, model, weights and solver settings, every default with its reason."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, TypeVar

import numpy as np

from benchmark.options import options_from_mapping
from benchmark.units import CONTROL_INTERVAL_S

BACKENDS = ("piqp", "cvxpy")
LINEARISATIONS = ("successive", "fixed")


@dataclass(frozen=True)
class LmpcOptions:
    """LMPC configuration; every default with its reason.

    horizon: 16 intervals (4 h). The slowest stable mode is ≈685 s, so 4 h sees every transient settle, and
    the sump integrator drifts visibly within it; horizons of 8 or 24 gave the same closed loop (measured on
    steps across the range: same settling, impurity peak within 1 ppm, sump within 12 mol).
    control_horizon: 4 free input moves, then the last input is held (move blocking): keeps the QP to 16 input
    variables, which is what makes a sub-millisecond QP possible; the plant settles within 2 intervals anyway.
    dt_s: 900 s, the control interval of the suite.
    linearisation: "successive" re-linearises at the current state and previous input each solve (≈1-2 ms
    with the discretisation). It predicts impurity far better than "fixed" (the reference point's model plus an
    output-bias correction): worst one-step impurity error 155 vs 542 ppm, median 0.02 vs 4.6 ppm, over steps
    spanning the range (tests/test_lmpc.py checks this); product tracking is alike with both.
    relinearise_tol: the successive linearisation keeps its last model (and the QP's matrices) while the state and
    the previous input lie within this distance of its point (`Lmpc.linearisation_distance`: the largest state
    change relative to the reference steady state's value of that state, or input change relative to its
    range), and predicts from there with the state's deviation; the matrix exponential of the discretisation is
    most of a re-linearisation's cost. 1e-5: a decision from a model kept that close differs from a re-linearised
    one by ≤ 1e-7 of the input range (measured over 855 decisions of lmpc, rule_lmpc and sbm on three default
    days; 4e-6 at distances up to 1e-4). Holding demand the plant moves ≈4e-7 per interval, so the model is
    kept for ≈20 intervals; setpoint moves re-linearise at once. 0 re-linearises at every new point.
    reduced_order: 0 keeps the full 60-state model (tank dropped). The condensed QP's size does not depend on
    the state dimension, so truncation buys little time; an order >= 2 projects the model on a balanced basis
    computed once at the reference point (the sump integrator, |λ| >= 0.999, kept exactly, the stable part
    balanced-truncated). Off that point order 8 keeps the step responses within 3.5 % and order 6 is
    off by 22 % (measured), hence no truncation by default.
    w_product, w_impurity, w_dt, w_sump: tracking weights on the scaled outputs (OUTPUT_SCALES). The product
    dominates (it is the setpoint); impurity is held more firmly than dT_IRC, which must rise with the load.
    w_move: weights of the scaled input moves (move / input range)², ordered like INPUT_NAMES; they set the
    closed-loop speed: a product step settles in 1-2 intervals (measured), as fast as the column itself
    (composition modes ≤ 685 s) allows at a 15-min sample time; 10x larger weights only add an interval.
    w_input: small regularisation of the scaled inputs towards the target's inputs (economic or nominal); it
    removes the redundancy between air flow and turbine split, which both only set the column vapour flow.
    slack_linear, slack_quadratic: penalties per scaled unit of soft-constraint violation; the linear one is
    an exact penalty (far above any tracking gradient), so violations happen only when they cannot be avoided.
    dt_backoff_k: the QP's dT_IRC band is tightened by this much at each end (constraint back-off). The economic
    targets sit 0.05 K above the 2 K floor at low load; without a back-off a load step from the top of the
    product range to its bottom dipped to 1.95 K on the plant, with 0.1 K it stays at 2.05 K (measured).
    backend: "piqp" (dense condensed QP solved by piqp directly) or "cvxpy" (the same QP through cvxpy +
    PIQP).
    qp_eps_abs, qp_eps_rel: PIQP tolerances, 100x tighter than its defaults: with the defaults a QP whose air
    flow sits on its bound came back 2e-4 (of the input range) off the optimum; these cost ≈1 more iteration.
    qp_max_iter: PIQP iteration limit; hitting it counts as a failed QP.
    """

    horizon: int = 16
    control_horizon: int = 4
    dt_s: float = CONTROL_INTERVAL_S
    linearisation: str = "successive"
    reduced_order: int = 0
    relinearise_tol: float = 1e-5
    w_product: float = 100.0
    w_impurity: float = 1.0
    w_dt: float = 0.1
    w_sump: float = 10.0
    w_move: tuple[float, float, float, float] = (20.0, 20.0, 20.0, 1.0)
    w_input: float = 0.01
    slack_linear: float = 1.0e4
    slack_quadratic: float = 1.0e4
    dt_backoff_k: float = 0.1
    backend: str = "piqp"
    qp_eps_abs: float = 1e-10
    qp_eps_rel: float = 1e-12
    qp_max_iter: int = 250

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"LMPC horizon must be an integer >= 1, got {self.horizon!r}")
        if not (isinstance(self.control_horizon, int) and 1 <= self.control_horizon <= self.horizon):
            raise ValueError(
                f"LMPC control_horizon must be an integer in [1, horizon={self.horizon}], "
                f"got {self.control_horizon!r}"
            )
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"LMPC dt_s must be positive, got {self.dt_s!r}")
        if self.linearisation not in LINEARISATIONS:
            raise ValueError(f"LMPC linearisation must be in {LINEARISATIONS}, got {self.linearisation!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"LMPC backend must be one of {BACKENDS}, got {self.backend!r}")
        if not (isinstance(self.reduced_order, int) and (self.reduced_order == 0 or self.reduced_order >= 2)):
            raise ValueError(
                f"LMPC reduced_order must be 0 (full model) or an integer >= 2, got {self.reduced_order!r}"
            )
        if not (np.isfinite(self.relinearise_tol) and self.relinearise_tol >= 0):
            raise ValueError(f"LMPC relinearise_tol must be finite and >= 0, got {self.relinearise_tol!r}")
        if len(self.w_move) != 4:
            raise ValueError(f"LMPC w_move needs 4 weights (one per input), got {self.w_move!r}")
        weights = (self.w_product, self.w_impurity, self.w_dt, self.w_sump, self.w_input, *self.w_move)
        if not all(np.isfinite(w) and w >= 0 for w in weights) or min(self.w_move) <= 0:
            raise ValueError(
                "LMPC weights must be finite and >= 0, and every w_move > 0 (keeps the QP strictly convex)"
            )
        if not (np.isfinite(self.dt_backoff_k) and 0.0 <= self.dt_backoff_k < 1.0):
            raise ValueError(f"LMPC dt_backoff_k must be in [0, 1) K, got {self.dt_backoff_k!r}")
        if not (self.slack_linear >= 0 and self.slack_quadratic > 0):
            raise ValueError("LMPC slack_linear must be >= 0 and slack_quadratic > 0")
        if not (self.qp_eps_abs > 0 and self.qp_eps_rel >= 0 and self.qp_max_iter >= 1):
            raise ValueError("LMPC qp_eps_abs must be > 0, qp_eps_rel >= 0 and qp_max_iter >= 1")

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> LmpcOptions:
        """Build from an options dict (e.g. a TOML table); unknown names, wrong types and refused values raise one
        ValueError (unknown names listed with the valid ones)."""
        values = dict(options or {})
        if "w_move" in values:  # a TOML array arrives as a list; the frozen options hold a (hashable) tuple
            values["w_move"] = tuple(float(v) for v in values["w_move"])
        return options_from_mapping(cls, values, "LMPC")


T = TypeVar("T")


def options_with_lmpc(cls: type[T], options: Mapping[str, Any] | None, label: str) -> T:
    """Options of a scheduler whose setpoints an LMPC executes: the ``lmpc`` sub-mapping becomes LmpcOptions
    (checked as such) first, then the whole table is checked as ``cls``."""
    values = dict(options or {})
    lmpc = values.get("lmpc", {})
    values["lmpc"] = lmpc if isinstance(lmpc, LmpcOptions) else LmpcOptions.from_mapping(lmpc)
    return options_from_mapping(cls, values, label)


def option_names() -> tuple[str, ...]:
    return tuple(f.name for f in fields(LmpcOptions))
