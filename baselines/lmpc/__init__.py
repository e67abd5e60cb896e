"""Linear MPC tracking a product-flow setpoint on the shared plant (the top-down layer's tracking controller).

Model (``model``): the exact linearisation of the plant DAE, algebraics eliminated, discretised with a zero-order
hold at the LMPC sample time and by default re-linearised at the current state and previous input before every
solve (successive linearisation; kept while the point moves less than ``relinearise_tol``): impurity is strongly
nonlinear in xi_top and the product flow bilinear in the inputs. The product tank is dropped (its dynamics are
production - demand, the scheduler's business); the sump holdup, an integrator, stays and is tracked through the
drain. State information: the simulator state from the
observation (the same for every controller), projected onto the reduced coordinates when a reduced model is chosen.

QP (``qp``, condensed: only inputs and slacks are variables): tracking of product, impurity, dT_IRC and sump
towards the setpoint and the target calculator's economic steady state there (``operating_point = "economic"``,
the default; the seed's nominal values with ``"nominal"``), input-move costs, a small regularisation towards the
target's inputs, hard input bounds, and the Table-1 outputs (impurity, dT_IRC, sump) as soft constraints with one
slack per output and step, penalised linearly (exact penalty) and quadratically. Outputs are predicted at the end
of each interval, where the episode scores them. Solved by PIQP directly (dense, the default) or through a
DPP-parametrised cvxpy problem with PIQP.
"""

from baselines.lmpc.controller import LmpcController, LmpcControllerOptions
from baselines.lmpc.model import (
    CONTROLLED_OUTPUTS,
    IMPURITY_FLOOR_PPM,
    OUTPUT_SCALES,
    SOFT_OUTPUTS,
    PredictionModel,
    balanced_basis,
    from_model_outputs,
    output_limits,
    prediction_matrices,
    to_model_outputs,
)
from baselines.lmpc.mpc import Lmpc, LmpcSolution
from baselines.lmpc.options import BACKENDS, LINEARISATIONS, LmpcOptions, option_names, options_with_lmpc
from baselines.lmpc.qp import QpData, QpResult
from baselines.lmpc.setpoint_range import RANGE_IMPURITY_FRACTION, check_setpoint, product_range

__all__ = [
    "BACKENDS",
    "CONTROLLED_OUTPUTS",
    "IMPURITY_FLOOR_PPM",
    "LINEARISATIONS",
    "OUTPUT_SCALES",
    "RANGE_IMPURITY_FRACTION",
    "SOFT_OUTPUTS",
    "Lmpc",
    "LmpcController",
    "LmpcControllerOptions",
    "LmpcOptions",
    "LmpcSolution",
    "PredictionModel",
    "QpData",
    "QpResult",
    "balanced_basis",
    "check_setpoint",
    "from_model_outputs",
    "option_names",
    "options_with_lmpc",
    "output_limits",
    "prediction_matrices",
    "product_range",
    "to_model_outputs",
]
