"""The one nitrogen ASU plant model shared by every controller."""

from benchmark.plant.economic import (
    EconomicPoint,
    TargetCalculator,
    economic_steady_state,
    operating_point,
    target_calculator,
)
from benchmark.plant.model import OUTPUT_NAMES, QUADRATURE_NAMES, PlantFunctions, StateLayout, plant_functions
from benchmark.plant.parameters import INPUT_NAMES, NOMINAL_INPUTS, InputBounds, PlantParameters
from benchmark.plant.simulator import (
    CONTROL_INTERVAL_S,
    DiscreteLinearModel,
    LinearModel,
    PlantError,
    PlantState,
    Stepper,
    StepResult,
    check_inputs,
    consistent_algebraics,
    evaluate_outputs,
    inputs_from_mapping,
    linearise,
    steady_state,
)

__all__ = [
    "CONTROL_INTERVAL_S",
    "INPUT_NAMES",
    "NOMINAL_INPUTS",
    "OUTPUT_NAMES",
    "QUADRATURE_NAMES",
    "DiscreteLinearModel",
    "EconomicPoint",
    "InputBounds",
    "LinearModel",
    "PlantError",
    "PlantFunctions",
    "PlantParameters",
    "PlantState",
    "StateLayout",
    "StepResult",
    "Stepper",
    "TargetCalculator",
    "check_inputs",
    "consistent_algebraics",
    "economic_steady_state",
    "evaluate_outputs",
    "inputs_from_mapping",
    "linearise",
    "operating_point",
    "plant_functions",
    "steady_state",
    "target_calculator",
]
