"""Top-down demand response: a scale-bridging model (SBM) scheduler handing production setpoints to the LMPC.

``identification``: closed-loop step tests of LMPC + plant give a low-order model of production versus its
setpoint and static maps of power, impurity and dT_IRC (``model``), cached by ``cache``. ``schedule``: a Pyomo
NLP over the rest of the day, solved by Ipopt. ``controller``: re-plans hourly from the measured tank and hands
the current setpoint to the LMPC. ``options``: SbmOptions.
"""

from baselines.sbm.cache import CACHE_ENV, PROJECT_ROOT, cache_directory, cache_key, sbm_model
from baselines.sbm.controller import SbmController
from baselines.sbm.identification import (
    SETTLED_AFTER,
    closed_loop_experiment,
    fit_dynamics,
    identification_setpoints,
    identify_sbm,
)
from baselines.sbm.model import SbmModel, hinge
from baselines.sbm.options import SbmOptions
from baselines.sbm.schedule import Schedule, ipopt_solver, plan_schedule, schedule_model, sump_return_floor

__all__ = [
    "CACHE_ENV",
    "PROJECT_ROOT",
    "SETTLED_AFTER",
    "SbmController",
    "SbmModel",
    "SbmOptions",
    "Schedule",
    "cache_directory",
    "cache_key",
    "closed_loop_experiment",
    "fit_dynamics",
    "hinge",
    "identification_setpoints",
    "identify_sbm",
    "ipopt_solver",
    "plan_schedule",
    "sbm_model",
    "schedule_model",
    "sump_return_floor",
]
