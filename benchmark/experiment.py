"""Experiment files (TOML): which controllers, with which options, on which scenario sets and seeds."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from benchmark.controller import (
    ControllerEntry,
    controller_entry,
    controller_names,
    is_seeded,
    register_controller,
    trained_controller_names,
)
from benchmark.metrics import INVENTORY_PRICES
from benchmark.options import check_keys, options_from_mapping
from benchmark.scenarios import FORECAST_KINDS, OPERATING_POINTS

EXPERIMENT_DIR = "experiments"
REFERENCE_CONTROLLER = "steady_state"  # what savings are measured against, unless an experiment names another
BOUND_CONTROLLER = "enmpc"  # the perfect-information bound, unless an experiment names another


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    options: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] | None = None  # None: the experiment's seeds if seeded, else (0,)


@dataclass(frozen=True)
class TrainingSpec:
    """What the suite itself reads of a trained controller's training; every other key of the ``[training]`` table
    is its trainer's (`benchmark.training.Trainer`: the RL agents' are in `agents.training_options`).

    ``steps``: the budget, which the runner's progress, time limit and estimate count in. ``eval_every``: steps
    between two evaluations of the learning curve the store keeps. ``bound``: False validates against savings
    instead of the bound, so the runner computes no bound cells for the validation days. ``train_days`` /
    ``validation_days``: scenario sets replacing the trainer's default training period and its held-out
    validation days ("": the trainer's own), whose references the runner computes as cells.
    """

    steps: int = 10_000
    eval_every: int = 1_000
    bound: bool = True
    train_days: str = ""
    validation_days: str = ""

    def __post_init__(self) -> None:
        for name in ("steps", "eval_every"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"[training] {name} must be an integer >= 1, got {value!r}")


# The suite's keys that hold for the whole run: its trainings share the validation days' references.
_RUN_WIDE_TRAINING_KEYS = ("bound", "train_days", "validation_days")
_SPEC_KEYS = tuple(f.name for f in fields(TrainingSpec))


@dataclass(frozen=True)
class TrainingTable:
    """The ``[training]`` table of an experiment file: how `run` (and `train --experiment`) trains the trained
    controllers. ``spec``: the suite's keys (`TrainingSpec`), checked when the file is read; ``options``: every
    other key, as the file gives them, for each trained controller's trainer to read with its options class when
    the run is planned (so a bad key stops the run before anything runs, and a file whose trained controllers are
    not installed here still loads); ``agents``: a sub-table per trained controller (``[training.rl_lmpc]``) that
    overrides, for it alone, ``steps``, ``eval_every`` and any trainer key."""

    spec: TrainingSpec = field(default_factory=TrainingSpec)
    options: dict[str, Any] = field(default_factory=dict)
    agents: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def from_mapping(cls, data: object, source: str) -> TrainingTable:
        if not isinstance(data, dict):
            raise ValueError(f"{source}: [training] must be a table")
        trained = trained_controller_names()
        agents = {k: v for k, v in data.items() if k in trained}
        for agent, table in agents.items():
            if not isinstance(table, dict):
                raise ValueError(f"{source}: [training.{agent}] must be a table, got {table!r}")
            fixed = sorted(set(table) & set(_RUN_WIDE_TRAINING_KEYS))
            if fixed:
                raise ValueError(f"{source}: [training.{agent}] key(s) {fixed} cannot be set per agent: they hold "
                                 "for the whole run")
        ours, theirs = _split({k: v for k, v in data.items() if k not in trained})
        table = cls(options_from_mapping(TrainingSpec, ours, f"{source}: [training]"), theirs, agents)
        for agent in agents:
            table.for_agent(agent)  # a bad override of the suite's keys is an error now, not when that agent trains
        return table

    def for_agent(self, agent: str) -> tuple[TrainingSpec, dict[str, Any]]:
        """``agent``'s spec and trainer keys: the table's, with its sub-table (if any) laid over them key by key."""
        laid = self.overridden(self.agents.get(agent, {}), f"[training.{agent}]")
        return laid.spec, laid.options

    def unapplied(self, agent: str) -> dict[str, dict[str, Any]]:
        """The sub-tables ``agent``'s training leaves unapplied, as a training's identity has always held them:
        none when it has its own (laid over the table, then dropped), every one when it has none."""
        return {} if agent in self.agents else self.agents

    def overridden(self, values: Mapping[str, Any], label: str = "[training]") -> TrainingTable:
        """The table with ``values`` laid over its top-level keys (the suite's over the spec, the others over the
        trainer's); a sub-table's own keys still win for its agent."""
        ours, theirs = _split(values)
        return replace(self, spec=options_from_mapping(TrainingSpec, {**asdict(self.spec), **ours}, label),
                       options={**self.options, **theirs})


def _split(values: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the suite's keys, the trainer's) of a ``[training]`` table."""
    return ({k: v for k, v in values.items() if k in _SPEC_KEYS},
            {k: v for k, v in values.items() if k not in _SPEC_KEYS})


@dataclass(frozen=True)
class Experiment:
    """What a run plays, and what it is scored against.

    ``operating_point``: where every episode starts, what the reference holds and what the LMPC tracks
    ("economic", the cheapest steady state at demand; "nominal", the seed paper's point). ``reference``: the
    controller every saving is measured against (``[reference]`` in the file). ``bound``: the perfect-information
    controller whose saving defines capture (``[bound]``; None skips it and leaves capture empty).
    ``inventory_price``: the statistic of a day's prices its end-of-day inventories are valued at
    (``[scoring]``; `benchmark.metrics.inventory_price`).
    """

    name: str
    controllers: tuple[ControllerSpec, ...]
    scenarios: tuple[str, ...] = ("default",)
    seeds: tuple[int, ...] = (0,)
    forecast: str = "perfect"
    training: TrainingTable = field(default_factory=TrainingTable)
    operating_point: str = "economic"
    reference: ControllerSpec = field(default_factory=lambda: ControllerSpec(REFERENCE_CONTROLLER))
    bound: ControllerSpec | None = field(default_factory=lambda: ControllerSpec(BOUND_CONTROLLER))
    inventory_price: str = "mean"

    def __post_init__(self) -> None:
        if self.inventory_price not in INVENTORY_PRICES:
            raise ValueError(f"unknown [scoring] inventory_price {self.inventory_price!r}; valid: "
                             f"{', '.join(INVENTORY_PRICES)}")
        if self.forecast not in FORECAST_KINDS:
            raise ValueError(f"unknown forecast kind {self.forecast!r}; valid: {', '.join(FORECAST_KINDS)}")
        if self.operating_point not in OPERATING_POINTS:
            raise ValueError(f"unknown operating_point {self.operating_point!r}; valid: {', '.join(OPERATING_POINTS)}")
        valid = controller_names()
        for spec in (*self.controllers, self.reference, *([self.bound] if self.bound else [])):
            if spec.name not in valid:
                raise ValueError(f"unknown controller {spec.name!r}; valid names: {', '.join(valid)}")
        if not self.controllers:
            raise ValueError("an experiment needs at least one controller")
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"an experiment's name (its run id by default) must be a non-empty string, got "
                             f"{self.name!r}")
        names = [spec.name for spec in self.controllers]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"controller(s) {twice} named more than once: each plays once per day and seed")
        if not self.scenarios or not all(isinstance(x, str) and x for x in self.scenarios):
            raise ValueError(f"scenarios must be a non-empty list of set names, days or CSV paths, got "
                             f"{list(self.scenarios)!r}")
        for seeds in (self.seeds, *(spec.seeds for spec in self.controllers if spec.seeds is not None)):
            check_seeds(seeds)

    def seeds_for(self, spec: ControllerSpec) -> tuple[int, ...]:
        if spec.seeds is not None:
            return spec.seeds
        # A seeded forecast makes every controller stochastic, so every controller then runs every seed.
        return self.seeds if is_seeded(spec.name) or self.forecast == "noisy" else (0,)

    def with_overrides(
        self,
        controllers: list[str] | None = None,
        scenarios: list[str] | None = None,
        seeds: list[int] | None = None,
        no_bound: bool = False,
    ) -> Experiment:
        specs = self.controllers
        if controllers:
            by_name = {s.name: s for s in self.controllers}
            specs = tuple(by_name.get(n, ControllerSpec(n)) for n in controllers)
        return replace(
            self,
            controllers=specs,
            scenarios=tuple(scenarios) if scenarios else self.scenarios,
            seeds=tuple(seeds) if seeds else self.seeds,
            bound=None if no_bound else self.bound,
        )


def check_seeds(seeds: object) -> None:
    """Seeds are a non-empty list of distinct integers >= 0 (a string "0,1" or -5 is a mistake, not a seed)."""
    values = list(seeds) if isinstance(seeds, list | tuple) else None
    if (not values or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in values)
            or len(set(values)) != len(values)):
        raise ValueError(f"seeds must be a non-empty list of distinct integers >= 0, e.g. [0, 1, 2], got {seeds!r}")


def _sequence(data: dict[str, Any], key: str, default: tuple, source: str) -> tuple:
    value = data.get(key, default)
    if not isinstance(value, list | tuple):
        raise ValueError(f"{source}: {key} must be a list, e.g. {key} = [{value!r}], got {value!r}")
    return tuple(value)


def _table(data: dict[str, Any], key: str, source: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict) or not all(isinstance(v, dict) for v in value.values()):
        raise ValueError(f"{source}: [{key}] must be a table of tables, e.g. [{key}.lmpc], got {value!r}")
    return value


def _inherit_training(training: object, register: dict[str, Any]) -> object:
    """``[training]`` with each ``like`` alias's sub-table laid over the sub-table of the controller it copies, so
    ``[training.direct_rl_50k]`` need only say what differs from ``[training.direct_rl]`` (key by key)."""
    if not isinstance(training, dict):
        return training  # TrainingTable.from_mapping says what is wrong with it
    merged = dict(training)
    for name, entry in register.items():  # in file order: an alias of an alias sees its base's table merged
        base = entry.get("like") if isinstance(entry, dict) else None
        if isinstance(merged.get(base), dict) and isinstance(merged.get(name, {}), dict):
            merged[name] = {**merged[base], **merged.get(name, {})}
    return merged


def parse_experiment(data: dict[str, Any], source: str) -> Experiment:
    known = ("name", "scenarios", "seeds", "forecast", "controllers", "training", "register", "operating_point",
             "reference", "bound", "scoring")
    check_keys(data, known, f"{source} top-level")
    # [register] name = "module:attribute" adds a user's own controller (treated as seeded, so that the
    # experiment's seeds reach it); a table [register.NAME] gives a whole registry entry (target, options, seeded,
    # trainer: see `benchmark.controller.ControllerEntry`).
    register = data.get("register", {})
    if not isinstance(register, dict) or not all(isinstance(t, str | dict) for t in register.values()):
        raise ValueError(f"{source}: [register] maps names to \"module:attribute\" strings or tables, got {register!r}")
    for name, target in register.items():
        register_controller(name, _registry_entry(target, source, name) if isinstance(target, dict) else target,
                            seeded=True)
    specs = []
    for name, options in _table(data, "controllers", source).items():
        options = dict(options)
        seeds = options.pop("seeds", None)
        if seeds is not None:
            check_seeds(seeds)
        specs.append(ControllerSpec(name, options, tuple(seeds) if seeds is not None else None))
    training = TrainingTable.from_mapping(_inherit_training(data.get("training", {}), register), source)
    roles = {role: _role_spec(data[role], source, role) for role in ("reference", "bound") if role in data}
    scoring = _scoring(data.get("scoring", {}), source)
    return Experiment(
        name=data.get("name", Path(source).stem),
        controllers=tuple(specs),
        scenarios=_sequence(data, "scenarios", ("default",), source),
        seeds=_sequence(data, "seeds", (0,), source),
        forecast=data.get("forecast", "perfect"),
        training=training,
        operating_point=data.get("operating_point", "economic"),
        **roles,
        **scoring,
    )


def _scoring(table: object, source: str) -> dict[str, str]:
    """``[scoring]``: ``inventory_price = "mean" | "median"`` (the statistic of a day's prices at which its
    end-of-day inventories are valued)."""
    if not isinstance(table, dict):
        raise ValueError(f"{source}: [scoring] must be a table, e.g. inventory_price = \"mean\", got {table!r}")
    check_keys(table, ("inventory_price",), f"{source}: [scoring]")
    return dict(table)


# [register.NAME] keys as an experiment file spells them: a ControllerEntry's options_class is "options" there.
_REGISTER_KEYS = {"target": "target", "options": "options_class", "seeded": "seeded", "trainer": "trainer"}


def _registry_entry(table: dict[str, Any], source: str, name: str) -> ControllerEntry:
    """``[register.NAME]``: a whole entry (``target`` and optionally ``options``, ``seeded``, ``trainer``), or
    ``like = "OTHER"``, a copy of another controller's entry under a new name (e.g. an RL agent with another
    ``[training.NAME]`` budget, which starts from ``[training.OTHER]``), with any of those keys changed."""
    label = f"{source}: [register.{name}]"
    check_keys(table, ("like", *_REGISTER_KEYS), label)
    if "target" not in table and "like" not in table:
        raise ValueError(f"{label} needs target = \"module:attribute\" or like = \"NAME\"")
    values = {_REGISTER_KEYS[k]: v for k, v in table.items() if k != "like"}
    if "like" in table:
        values = {**asdict(controller_entry(table["like"])), **values}
    return options_from_mapping(ControllerEntry, values, label)


def _role_spec(table: object, source: str, role: str) -> ControllerSpec | None:
    """``[reference]`` / ``[bound]``: ``controller = NAME`` plus that controller's options; ``[bound]`` may say
    ``controller = "none"`` to skip the bound."""
    if not isinstance(table, dict) or not isinstance(table.get("controller"), str):
        raise ValueError(f"{source}: [{role}] needs controller = \"NAME\" (and optionally that controller's options)")
    options = dict(table)
    name = options.pop("controller")
    if role == "bound" and name == "none":
        return None
    return ControllerSpec(name, options)


def bundled_profiles() -> list[str]:
    """The names of the bundled experiment profiles (`benchmark/experiments/*.toml`)."""
    return sorted(p.name.removesuffix(".toml") for p in (resources.files("benchmark") / EXPERIMENT_DIR).iterdir()
                  if p.name.endswith(".toml"))


def load_experiment(path_or_name: str | Path) -> Experiment:
    """Load a TOML experiment file, or a bundled profile by name (`bundled_profiles`)."""
    path = Path(path_or_name)
    if path.suffix == ".toml" and path.exists():
        text, source = path.read_text(), str(path)
    else:
        bundled = resources.files("benchmark") / EXPERIMENT_DIR / f"{path_or_name}.toml"
        if not bundled.is_file():
            raise ValueError(f"no experiment file {path_or_name!r}; bundled profiles: "
                             f"{', '.join(bundled_profiles())}")
        text, source = bundled.read_text(), f"{path_or_name}.toml"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{source}: invalid TOML: {err}") from err
    return parse_experiment(data, source)
