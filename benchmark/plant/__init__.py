"""The one nitrogen ASU plant model shared by every controller.

Names are imported from their module on first use (PEP 562), so reading a piece of the plant's data (its
parameters, the input names) does not load CasADi: the read path (store, tables, reports) stays free of solvers.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "economic": ("SUMP_SHORTFALL_J_PER_MOL", "SUMP_SURPLUS_J_PER_MOL", "EconomicPoint", "TargetCalculator",
                 "economic_steady_state", "operating_point", "target_calculator"),
    "model": ("OUTPUT_NAMES", "QUADRATURE_NAMES", "PlantFunctions", "StateLayout", "plant_functions"),
    "parameters": ("INPUT_NAMES", "NOMINAL_INPUTS", "InputBounds", "PlantParameters"),
    "simulator": ("CONTROL_INTERVAL_S", "DiscreteLinearModel", "LinearModel", "PlantError", "PlantState", "Stepper",
                  "StepResult", "check_inputs", "consistent_algebraics", "evaluate_outputs", "inputs_from_mapping",
                  "linearise", "steady_state"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # found once; later look-ups are ordinary attribute reads
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
