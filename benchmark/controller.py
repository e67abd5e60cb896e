"""The Controller protocol every method implements, and the registry the runner finds them by.

A controller sees an ``Observation`` each control interval and answers with an ``Action``. It never touches the
plant or scores itself: the episode applies the action to the shared plant and the scorer reads the trajectory.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from benchmark.plant import PlantParameters, PlantState

if TYPE_CHECKING:
    from benchmark.scenarios import Scenario


@dataclass(frozen=True)
class Observation:
    """What a controller may know at the start of interval ``step``.

    ``state`` is the simulator's full state: the suite scores scheduling and control, not estimation, so every
    controller gets the same perfect state information (a controller may ignore it and use ``outputs``).
    ``forecast`` holds the price forecast for the intervals step, step+1, ... up to the end of the scenario's
    look-ahead (96 + 48 - step values, currency/MWh).
    """

    step: int
    time_s: float
    outputs: Mapping[str, float]
    state: PlantState
    previous_inputs: np.ndarray
    forecast: np.ndarray


@dataclass(frozen=True)
class Action:
    """Plant inputs (n_mac_mol_s, xi_tur, xi_top, f_drain_mol_s) for the next interval, with solver health.

    ``solved`` says whether this decision ran an optimisation (False for a plan look-up between re-solves), so
    decision-time percentiles are taken over real solves.
    """

    inputs: np.ndarray
    solver_status: str = "ok"
    solver_failed: bool = False
    solved: bool = True
    stats: Mapping[str, float] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self, scenario: Scenario) -> None: ...

    def act(self, observation: Observation) -> Action: ...


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller factory receives; options come from the experiment file."""

    name: str
    params: PlantParameters
    options: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    store_path: str | None = None
    run_id: str | None = None


ControllerFactory = Callable[[ControllerConfig], Controller]

# Name -> "module:attribute" of a factory. Imported on first use, so `benchmark` never imports the packages
# that implement controllers (dependencies point one way).
_REGISTRY: dict[str, str] = {
    "steady_state": "baselines.steady_state:SteadyStateController",
    "lmpc": "baselines.lmpc:LmpcController",
    "sbm": "baselines.sbm:SbmController",
    "enmpc": "baselines.enmpc:EnmpcController",
    "direct_rl": "agents.policy:direct_rl_controller",
    "rl_lmpc": "agents.policy:rl_lmpc_controller",
}


# Controllers whose behaviour depends on the seed (trained policies); the others are deterministic and are run
# once per scenario unless the forecast itself is seeded.
_SEEDED: set[str] = {"direct_rl", "rl_lmpc"}


BUILT_IN_CONTROLLERS = frozenset(_REGISTRY)


def register_controller(name: str, target: str, seeded: bool = False) -> None:
    """Register a controller factory given as 'module:attribute' under a new name (a built-in name cannot be
    taken over: its cells would be mistaken for the real controller's)."""
    if ":" not in target:
        raise ValueError(f"controller target must look like 'module:attribute', got {target!r}")
    if name in BUILT_IN_CONTROLLERS and _REGISTRY[name] != target:
        raise ValueError(f"{name!r} is a built-in controller and cannot be registered again; choose another name "
                         f"for {target!r}")
    _REGISTRY[name] = target
    if seeded:
        _SEEDED.add(name)


def is_seeded(name: str) -> bool:
    return name in _SEEDED


# Controllers that play a policy trained by `python -m benchmark train` and stored in the run.
TRAINED_CONTROLLERS = ("direct_rl", "rl_lmpc")


def controller_names() -> list[str]:
    return sorted(_REGISTRY)


def available_controller_names() -> list[str]:
    """Registered controllers whose implementation can be imported here."""
    names = []
    for name in controller_names():
        try:
            controller_factory(name)
        except (ImportError, AttributeError):
            continue
        names.append(name)
    return names


def controller_target(name: str) -> str:
    if name not in _REGISTRY:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(controller_names())}")
    return _REGISTRY[name]


def target_source_hash(target: str) -> str:
    """sha256 (16 hex) of the source file of a target's module ('' if it has none, e.g. a built-in module): part
    of a cell's identity, so editing a user's controller makes new cells."""
    module_name = target.split(":")[0]
    try:
        spec = importlib.util.find_spec(module_name)
    except (ImportError, ValueError):
        return ""
    origin = getattr(spec, "origin", None) if spec is not None else None
    if not origin or not Path(origin).is_file():
        return ""
    return hashlib.sha256(Path(origin).read_bytes()).hexdigest()[:16]


def load_factory(target: str) -> ControllerFactory:
    module_name, attr = target.split(":")
    return getattr(importlib.import_module(module_name), attr)


def controller_factory(name: str) -> ControllerFactory:
    return load_factory(controller_target(name))


def make_controller(config: ControllerConfig, target: str | None = None) -> Controller:
    """Build a controller by registered name, or from an explicit 'module:attribute' target."""
    return load_factory(target or controller_target(config.name))(config)
