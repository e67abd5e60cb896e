"""The Controller protocol every method implements, and the registry the runner finds them by.

A controller sees an ``Observation`` each control interval and answers with an ``Action``. It never touches the
plant or scores itself: the episode applies the action to the shared plant and the scorer reads the trajectory.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from benchmark.records import TrainedPolicy

if TYPE_CHECKING:
    import numpy as np

    from benchmark.plant import PlantParameters, PlantState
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
    """``reset`` starts a day, ``act`` decides each interval of it. The episode resets a controller before its
    first ``act`` and checks the order and the answer (`benchmark.episode.PlayedController`), so a controller
    need not guard against being asked to act before its day has begun."""

    name: str

    def reset(self, scenario: Scenario) -> None: ...

    def act(self, observation: Observation) -> Action: ...


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller factory receives: options from the experiment file; for a trained controller the
    ``policy`` its training cell produced (the runner passes it in; nothing below the runner opens the store)."""

    name: str
    params: PlantParameters
    options: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    store_path: str | None = None  # where caches beside the result store go (SBM's identified model)
    policy: TrainedPolicy | None = None


@dataclass(frozen=True)
class ControllerEntry:
    """What the suite knows of a controller: the registry's one place for it.

    ``target``: "module:attribute" of its factory (a class or function taking a `ControllerConfig`).
    ``options_class``: "module:attribute" of the one owner of its options, a frozen dataclass whose
    ``from_mapping(options)`` raises ValueError for an unknown key or a bad value (built with
    `benchmark.options.options_from_mapping`); the factory reads its options with it, and the runner checks every
    controller's options with it before any cell runs. "" leaves the options to the factory (the short
    registration ``name = "module:attribute"``): building the controller is then their check. ``seeded``: its
    behaviour depends on the seed, so it runs once per experiment seed (the others once per day). ``trainer``: for
    a trained controller, "module:attribute" of its `Trainer` (`benchmark.training`); the runner trains a policy
    per seed as a cell and plays it.
    Targets are imported on first use, so `benchmark` never imports the packages that implement controllers.
    """

    target: str
    options_class: str = ""
    seeded: bool = False
    trainer: str = ""

    def __post_init__(self) -> None:
        for name in ("target", "options_class", "trainer"):
            value = getattr(self, name)
            if not isinstance(value, str):
                raise ValueError(f"controller {name} must be a 'module:attribute' string, got {value!r}")
            module, colon, attr = value.partition(":")
            if (value or name == "target") and not (module and colon and attr and ":" not in attr):
                raise ValueError(f"controller {name} must look like 'module:attribute' (one colon), got {value!r}")
        if self.trainer and not self.seeded:
            raise ValueError("a trained controller is seeded (one policy per seed)")
        if self.trainer and not self.options_class:
            raise ValueError("a trained controller names its options_class: it cannot be built to check its "
                             "options before its policy is trained")

    @property
    def trained(self) -> bool:
        return bool(self.trainer)


_BUILT_IN: dict[str, ControllerEntry] = {
    "steady_state": ControllerEntry("baselines.steady_state:SteadyStateController",
                                    "baselines.steady_state:SteadyStateOptions"),
    "lmpc": ControllerEntry("baselines.lmpc:LmpcController", "baselines.lmpc:LmpcControllerOptions"),
    "sbm": ControllerEntry("baselines.sbm:SbmController", "baselines.sbm:SbmOptions"),
    "rule_lmpc": ControllerEntry("baselines.rule:RuleController", "baselines.rule:RuleOptions"),
    "enmpc": ControllerEntry("baselines.enmpc:EnmpcController", "baselines.enmpc:EnmpcOptions"),
    "direct_rl": ControllerEntry("agents.policy:direct_rl_controller", "agents.policy:PolicyOptions",
                                 seeded=True, trainer="agents.training:DIRECT_RL_TRAINER"),
    "rl_lmpc": ControllerEntry("agents.policy:rl_lmpc_controller", "agents.policy:PolicyOptions",
                               seeded=True, trainer="agents.training:RL_LMPC_TRAINER"),
}
BUILT_IN_CONTROLLERS = frozenset(_BUILT_IN)
ENTRY_POINT_GROUP = "asu_dr_bench.controllers"
_REGISTRY: dict[str, ControllerEntry] = dict(_BUILT_IN)
_ENTRY_POINTS_LOADED = False


def _registry() -> dict[str, ControllerEntry]:
    """The registry, with the controllers third-party packages declare under the entry-point group
    ``asu_dr_bench.controllers`` (name = "module:attribute" of a `ControllerEntry`, or of a factory)."""
    global _ENTRY_POINTS_LOADED
    if not _ENTRY_POINTS_LOADED:
        _ENTRY_POINTS_LOADED = True
        for point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if point.name not in _BUILT_IN:
                loaded = point.load()
                _REGISTRY.setdefault(point.name, loaded if isinstance(loaded, ControllerEntry)
                                     else ControllerEntry(point.value))
    return _REGISTRY


def register_controller(name: str, target: str | ControllerEntry, seeded: bool = False) -> None:
    """Register a controller under a new name: a factory given as 'module:attribute', or a whole
    `ControllerEntry`. A built-in name cannot be taken over (its cells would be mistaken for the real one's)."""
    entry = target if isinstance(target, ControllerEntry) else ControllerEntry(target, seeded=seeded)
    if name in BUILT_IN_CONTROLLERS:
        if entry.target != _BUILT_IN[name].target:
            raise ValueError(f"{name!r} is a built-in controller and cannot be registered again; choose another "
                             f"name for {entry.target!r}")
        return
    _registry()[name] = entry


def unregister_controller(name: str) -> None:
    """Remove a registered (not built-in) controller."""
    if name in BUILT_IN_CONTROLLERS:
        raise ValueError(f"{name!r} is a built-in controller and cannot be removed")
    _registry().pop(name, None)


def controller_entry(name: str) -> ControllerEntry:
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(sorted(registry))}")
    return registry[name]


def is_seeded(name: str) -> bool:
    return controller_entry(name).seeded


def is_trained(name: str) -> bool:
    return controller_entry(name).trained


def trained_controller_names() -> list[str]:
    """Registered controllers that play a trained policy."""
    return [name for name in controller_names() if is_trained(name)]


def controller_names() -> list[str]:
    return sorted(_registry())


def available_controller_names() -> list[str]:
    """Registered controllers whose implementation can be imported here."""
    names = []
    for name in controller_names():
        try:
            check_importable(name)
        except ValueError:
            continue
        names.append(name)
    return names


def check_importable(name: str) -> None:
    """Import what the registry entry of ``name`` names (factory, options class, trainer); ValueError naming the
    controller, the target and the error when one does not import (whatever the module raises)."""
    entry = controller_entry(name)
    for role, target in (("target", entry.target), ("options_class", entry.options_class),
                         ("trainer", entry.trainer)):
        if not target:
            continue
        try:
            load_target(target)
        except Exception as err:
            raise ValueError(f"controller {name}: its {role} {target!r} cannot be imported: "
                             f"{type(err).__name__}: {err}") from err


def controller_target(name: str) -> str:
    return controller_entry(name).target


def check_options(name: str, options: Mapping[str, Any]) -> bool:
    """Read ``options`` with the controller's options class (ValueError names the problem); False when its entry
    names none (then only building the controller checks them)."""
    target = controller_entry(name).options_class
    if not target:
        return False
    load_target(target).from_mapping(dict(options))
    return True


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


def load_target(target: str) -> Any:
    """What a "module:attribute" string names (a factory, an options class, a trainer, a command's hook),
    its module imported on first use."""
    module_name, attr = target.split(":")
    return getattr(importlib.import_module(module_name), attr)


def make_controller(config: ControllerConfig, target: str | None = None) -> Controller:
    """Build a controller by registered name, or from an explicit 'module:attribute' target."""
    return load_target(target or controller_target(config.name))(config)
