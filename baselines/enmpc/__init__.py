"""Economic NMPC on the full plant DAE: the perfect-information bound of the suite.

The plant's own CasADi functions (``plant_functions(params).dae`` / ``.outputs`` / ``.quadrature``) are discretised
by Radau collocation on the quarter-hour control grid (piecewise-constant inputs, one or more finite elements per
interval) and the economic NLP is solved by Ipopt (MUMPS, exact Hessian). In closed loop the horizon shrinks to
the end of the day; with a perfect forecast the day is solved once and its plan played through the plant (re-solved
only if the plant leaves it), otherwise the problem is re-solved every ``resolve_every`` intervals
(``EnmpcOptions.replan``), warm-started from the previous solution shifted; between solves the stored plan is
applied.

NLP layout. The decision vector is one block per control interval, ``[u (4), X (m·n_x), Z (m·n_z)]`` with
m = degree · elements collocation points, followed by the global variables (one slack per terminal condition when
they are valued: tank, then sump). The constraints are one block per interval, ``[collocation (m·(n_x + n_z)), path
outputs (m·n_out)]``, followed by the global ones. Shifting a solution by k intervals is therefore slicing off k blocks.
Variables are scaled by the nominal steady state (inputs to [0, 1] of their range), ODE residuals by the same state
scale, path outputs by their bound magnitude.

Path constraints (``benchmark.constraints.PATH_CONSTRAINTS``) hold at every collocation point; Radau's last point of
every element is its end, so every interval end is included. Bounds on plain states (tank, sump) are variable
bounds, the others (impurity, ΔT_IRC) nonlinear constraints.

Derivatives ("structured", the default): every interval is the same SX function of (x_start, block), so its
Jacobian and Lagrangian Hessian are generated once as small SX functions, mapped over the horizon and assembled
with a constant selection matrix. A full day builds in 0.2 s, where letting CasADi expand the whole NLP to SX and
differentiate it takes 11–15 s per horizon length, for about the same evaluation speed.

Terminal conditions (see ``EnmpcOptions``): by default the objective is the scorer's adjusted cost itself, the
electricity plus the valuation of the tank's deviation from ``TERMINAL_TANK_MOL`` and the sump's from its day-start
holdup (`benchmark.metrics.inventory_value`), so the bound optimises the score it normalises; ``terminal = "hard"``
makes both equalities instead (the seed's formulation). Both are integrators, so without a terminal condition the
day's plan would store or spend their contents unpaid (measured with a free sump on the first default day: it
ended 2 530 mol above a nominal start of 10 000 mol, 1 970 mol below an economic start of 14 500 mol).

Cold solves start from an implicit-Euler solve of the same problem (see ``EnmpcOptions.initialisation``).

Modules: ``options``, ``nlp`` (the collocation NLP), ``problem`` (solving it), ``solution``, ``controller``
(closed loop, re-solves) and ``process`` (the process-wide solver settings).
"""

from baselines.enmpc.controller import EnmpcController, SolveRecord
from baselines.enmpc.nlp import CollocationNlp, radau_collocation
from baselines.enmpc.options import (
    DERIVATIVE_MODES,
    INITIALISATIONS,
    REPLAN_MODES,
    TERMINAL_MODES,
    TERMINAL_SUMP_MODES,
    EnmpcOptions,
)
from baselines.enmpc.problem import EnmpcProblem, StopOnRequest, enmpc_problem
from baselines.enmpc.process import apply_process_settings
from baselines.enmpc.solution import ACCEPTED_STATUSES, ENERGY_NAMES, EnmpcSolution, WarmStart

__all__ = [
    "ACCEPTED_STATUSES",
    "DERIVATIVE_MODES",
    "ENERGY_NAMES",
    "INITIALISATIONS",
    "REPLAN_MODES",
    "TERMINAL_MODES",
    "TERMINAL_SUMP_MODES",
    "CollocationNlp",
    "EnmpcController",
    "EnmpcOptions",
    "EnmpcProblem",
    "EnmpcSolution",
    "SolveRecord",
    "StopOnRequest",
    "WarmStart",
    "apply_process_settings",
    "enmpc_problem",
    "radau_collocation",
]
