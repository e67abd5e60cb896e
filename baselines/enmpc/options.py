"""eNMPC options: discretisation, terminal conditions, Ipopt and process settings, every default with its reason."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from benchmark.options import options_from_mapping
from benchmark.units import STEPS_PER_DAY

DERIVATIVE_MODES = ("structured", "expand", "mx")
INITIALISATIONS = ("rule", "coarse", "steady")
TERMINAL_MODES = ("valued", "hard")
TERMINAL_SUMP_MODES = ("start", "free")
REPLAN_MODES = ("auto", "periodic", "once")
_INT_OPTIONS = ("resolve_every", "degree", "elements_per_interval", "max_iter")


@dataclass(frozen=True)
class EnmpcOptions:
    """Options of the eNMPC; every default is stated with why.

    Terminal conditions, both at the end of the solved horizon. In closed loop that end is always the day end
    ``day_end`` (the horizon shrinks to it), so a short ``horizon`` is a short day that both conditions close; a
    horizon that stops before the day end never occurs there. Solving an ``EnmpcProblem`` directly, its end is
    taken as the day end.

    - Tank: ``n_tank_mol`` against ``TERMINAL_TANK_MOL`` (the seed's target).
    - Sump (``terminal_sump``): "start" (default) targets ``sump_holdup_mol``'s day-start value, the plant's state
      at step 0, which every re-solve of the shrinking horizon targets (not the holdup it starts from); "free"
      leaves it unvalued and unconstrained (within its path bounds).

    ``terminal`` treats both alike: "valued" (default) adds the scorer's own valuation of each end-of-day deviation
    to the objective (`benchmark.metrics.inventory_value`, through slack variables), so the bound minimises exactly
    the adjusted cost every controller is scored on and no schedule can beat it by leaving inventory; "hard" fixes
    the last interval-end state on its target by equal variable bounds (the seed paper's formulation).
    """

    # Last interval (exclusive, counted from the start of the day) the shrinking horizon plans to; None = end of
    # day (96). A shorter value makes a short "day", e.g. for tests; the terminal constraint then applies there.
    horizon: int | None = None
    # When the closed loop re-solves. "periodic": every ``resolve_every`` intervals. "once": the day's first plan is
    # played to the end and re-solved only when the plant leaves it (``drift_tol``, or a measured path violation
    # the scorer would count). "auto": "once" when the day's forecast is perfect (``Scenario.forecast_kind``, read
    # in ``reset``), "periodic" otherwise. With perfect prices on the plant the plan was built from, a re-solve
    # re-finds the plan it started from (measured: re-solving once a day instead of hourly moved a day's adjusted
    # cost by 6e-6 relative), while the 23 warm re-solves cost half the day's time and a solver of every horizon
    # length (≈150 MB each) in memory; a forecast that errs needs the feedback.
    replan: str = "auto"
    # Re-solve in "once" mode when a measured path-constrained output (impurity, ΔT_IRC, tank, sump) is further from
    # the plan's prediction than this share of its constraint's range (1e-2: 15 ppm, 0.03 K, 26 000 mol, 100 mol).
    # The plan meets a plant integrated by IDAS, not by collocation. Outputs, not states: a state-wise measure
    # fired on trace O2 holdups of single trays (1-2 % of 0.3-8 mol) that move no constraint and no cost, and
    # re-solved twice a day for nothing (measured on epex_da/2024-07-07: 7 s of the day's 53).
    drift_tol: float = 1e-2
    # Re-solve every hour in "periodic" mode: day-ahead prices are hourly, and a warm re-solve costs about a second.
    resolve_every: int = 4
    # Radau degree 3 (order 5) on one element per 900-s interval reproduces the plant's day energy to ≈1e-6 and
    # the impurity at interval ends to ≤0.3 ppm on a volatile day (≤6 ppm right after a 20 mol/s air step);
    # degree 2 solves twice as fast but misses the impurity by ≈8 ppm after that day's first move.
    degree: int = 3
    elements_per_interval: int = 1
    # Ipopt tolerance on the scaled problem; 1e-6 leaves the economics unchanged to ≈1e-7 relative.
    tol: float = 1e-6
    max_iter: int = 500
    # Terminal conditions (tank, and the sump unless terminal_sump is "free"): "valued" (the scorer's valuation in
    # the objective: the bound optimises the score it normalises) or "hard" (equalities, the seed's formulation).
    # One switch for both: they are the same kind of condition, a day balance on an integrator.
    terminal: str = "valued"
    # Terminal sump holdup: "start" (valued against, or fixed at, its day-start value) or "free" (neither). The
    # sump is an integrator; left free the plan ends the day ≈2 000-2 500 mol off its start, liquid spent unpaid.
    terminal_sump: str = "start"
    # Input-move regularisation [currency per squared move in units of the input range]: breaks ties on days when
    # prices hardly differ and steadies Ipopt (measured on a negative-price day: 79 iterations instead of 123, the
    # day's cost higher by 0.012 currency, 0.01 % of its gross energy cost).
    move_weight: float = 0.01
    # The NLP objective is objective_scale · Σ (price_k / mean|price|) · E_k [MWh] + the same-scaled terms:
    # normalising by the mean price makes Ipopt's path independent of the price level; 1000 per MWh puts the
    # gradient in the scaled inputs at O(10) (measured on a full day: 46 iterations, 52 at 300).
    objective_scale: float = 1000.0
    # "structured": mapped per-interval SX derivatives (fast build, fast evaluation); "expand": CasADi expands the
    # NLP to SX and differentiates it (same evaluation speed, 10-15 s build); "mx": CasADi's MX derivatives
    # (fast build, 4x slower evaluation). Kept selectable so the speed comparison can be rerun.
    derivatives: str = "structured"
    # Warm-start Ipopt's multipliers from the shifted previous solution as well as its primal point.
    warm_start_duals: bool = True
    # Keep freed memory mapped (glibc mallopt, process-wide): MUMPS allocates its factor workspace anew on every
    # factorisation, and returning it to the kernel each time cost page faults (measured: 1.0 s of kernel time in
    # a 12.6-s cold solve, 38 s of 76 s on a loaded machine; 0.1 s with the heap kept).
    keep_heap: bool = True
    # Threads of the OpenBLAS bundled with CasADi, which runs MUMPS's dense kernels; None leaves its default (one
    # per core). One: with two threads on two busy cores they spin in the kernel (measured: a cold solve took
    # 105 s, 54 s of it kernel time, against 42 s single-threaded); on idle cores two threads gained only ≈10 %.
    solver_threads: int | None = 1
    # Cold-start guess: "coarse" solves the same problem on implicit Euler (degree 1, a third of the variables)
    # from the steady state and interpolates it onto the collocation grid; "steady" starts from the constant
    # steady state. Measured (full day, cold): 18.7 / 12.1 / 7.1 / 4.1 s against 43 / 27 / 10 / 4.7 s on a
    # negative-price, a negative, a volatile and a calm day: Ipopt's long non-convex approach to a load-shifting
    # optimum is then walked on the small problem. "rule" (default) starts that coarse solve from the price-rank
    # rule's load shift (`EnmpcProblem.rule_start`) instead of the steady state. Measured on the 26 default and
    # validation days: coarse iterations 2 267 -> 1 918 in all, CPU 631 -> 565 s (median 23.3 -> 20.6 s a day,
    # ten days slower, up to 1.7x); the same optimum to 1e-8 on 25 days, and 1.64 (1.2 %) cheaper in adjusted
    # cost on epex_id3/2024-07-06, a day of negative mean price on which it ends the tank short, which the
    # scorer credits (docs/findings.md, "Speed").
    initialisation: str = "rule"
    # Extra Ipopt options passed through unchanged (e.g. {"print_level": 5, "print_timing_statistics": "yes"}).
    ipopt_options: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.horizon is not None and not 1 <= self.horizon <= STEPS_PER_DAY:
            raise ValueError(f"horizon must be in 1..{STEPS_PER_DAY} intervals or None, got {self.horizon}")
        for name in _INT_OPTIONS:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.solver_threads is not None and self.solver_threads < 1:
            raise ValueError(f"solver_threads must be a positive integer or None, got {self.solver_threads}")
        if self.degree > 9:
            raise ValueError(f"degree must be at most 9 (Radau collocation), got {self.degree}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")
        if self.terminal not in TERMINAL_MODES:
            raise ValueError(f"terminal must be one of {TERMINAL_MODES}, got {self.terminal!r}")
        if self.terminal_sump not in TERMINAL_SUMP_MODES:
            raise ValueError(f"terminal_sump must be one of {TERMINAL_SUMP_MODES}, got {self.terminal_sump!r}")
        if self.move_weight < 0:
            raise ValueError("move_weight must be non-negative")
        if not self.objective_scale > 0:
            raise ValueError(f"objective_scale must be positive, got {self.objective_scale}")
        if self.derivatives not in DERIVATIVE_MODES:
            raise ValueError(f"derivatives must be one of {DERIVATIVE_MODES}, got {self.derivatives!r}")
        if self.replan not in REPLAN_MODES:
            raise ValueError(f"replan must be one of {REPLAN_MODES}, got {self.replan!r}")
        if not self.drift_tol > 0:
            raise ValueError(f"drift_tol must be positive, got {self.drift_tol}")
        if self.initialisation not in INITIALISATIONS:
            raise ValueError(f"initialisation must be one of {INITIALISATIONS}, got {self.initialisation!r}")

    @property
    def day_end(self) -> int:
        return STEPS_PER_DAY if self.horizon is None else self.horizon

    @property
    def points(self) -> int:
        """Collocation points per control interval."""
        return self.degree * self.elements_per_interval

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None) -> EnmpcOptions:
        """Build from an options dict (e.g. a TOML table): the ``ipopt_options`` table becomes a sorted tuple (the
        options are hashable: they key the problem cache) and integral floats of the integer options ints; then
        the one options check (unknown names, wrong types, refused values)."""
        kwargs = dict(options or {})
        if "ipopt_options" in kwargs:
            passthrough = kwargs["ipopt_options"]
            items = passthrough.items() if isinstance(passthrough, Mapping) else passthrough
            kwargs["ipopt_options"] = tuple(sorted((str(k), v) for k, v in items))
        for name in (*_INT_OPTIONS, "horizon", "solver_threads"):
            value = kwargs.get(name)
            if isinstance(value, float) and value.is_integer():
                kwargs[name] = int(value)
        return options_from_mapping(cls, kwargs, "eNMPC")
