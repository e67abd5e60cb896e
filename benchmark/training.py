"""Training as cells: a trained controller's policy per seed is a content-addressed unit of work like a play cell.

A `TrainingCell` names the agent, its `TrainingSpec` (budget, evaluations, training and validation days) and its
trainer's options (what else its ``[training]`` table says, read by the trainer's options class), the seed, the
operating point, the plant and the code version; its hash is the policy's identity, so a policy is trained once
and found again by every later run (and a play cell's identity holds that hash). The runner computes the validation
days' references first (the steady state and the eNMPC bound on each day, ordinary cells in the store), hands them
to the cell, and runs the cell on its executor (local pool or Dask) with `execute_training`, which returns a
`TrainingRecord`: the shipped checkpoint, the learning curve and the record of the run. A controller's `Trainer`
(named by its registry entry) does the training itself.

A running training writes its step count to ``progress_file`` (when given) every few hundred steps, so the
runner's progress display can add up steps across workers that share its file system.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any, Protocol

import pandas as pd

from benchmark.controller import load_target, target_source_hash
from benchmark.experiment import BOUND_CONTROLLER, REFERENCE_CONTROLLER, TrainingSpec, TrainingTable
from benchmark.identity import code_version, identity_hash
from benchmark.plant import PlantParameters
from benchmark.records import TrainingRecord
from benchmark.scenarios import Scenario
from benchmark.stop import STOP_REQUESTED
from benchmark.store import Store


@dataclass(frozen=True)
class ValidationReference:
    """A validation day's references: the reference's adjusted cost and energy, the bound's adjusted cost."""

    scenario: str
    scenario_hash: str
    reference_cost: float
    reference_energy_mwh: float
    mean_abs_price: float
    bound_cost: float  # NaN without a bound (or when the bound failed on the day)

    @property
    def money_at_stake(self) -> float:
        return self.reference_energy_mwh * self.mean_abs_price

    @property
    def opportunity(self) -> float:
        return self.reference_cost - self.bound_cost

    @classmethod
    def from_kpis(cls, scenario: Scenario, reference: Mapping[str, float],
                  bound: Mapping[str, float] | None) -> ValidationReference:
        return cls(scenario.name, scenario.content_hash, float(reference["adjusted_cost"]),
                   float(reference["energy_mwh"]), float(reference["mean_abs_price"]),
                   float(bound["adjusted_cost"]) if bound is not None else math.nan)


class MissingReferences(ValueError):
    """Validation days whose finished reference and bound cells a result store does not hold."""

    def __init__(self, store_path: str | Path, days: Sequence[str]) -> None:
        super().__init__(f"{store_path} has no {REFERENCE_CONTROLLER} and {BOUND_CONTROLLER} cells of "
                         f"{', '.join(days)} with this content")
        self.days = list(days)


def stored_references(store_path: str | Path, scenarios: Sequence[Scenario]) -> list[ValidationReference]:
    """Each day's references from the store's latest finished reference and bound cells of the same day content
    (any run's: a run's validation phase, or `run --controller steady_state,enmpc` on the days); raises
    `MissingReferences` naming every day without both."""
    table = Store(store_path, read_only=True).cells()
    table = table[table["status"] == "ok"].sort_values("created_at")
    references, missing = [], []
    for day in scenarios:
        rows = table[table["scenario_hash"] == day.content_hash]
        latest = {c: rows[rows["controller"] == c] for c in (REFERENCE_CONTROLLER, BOUND_CONTROLLER)}
        if any(len(cells) == 0 for cells in latest.values()):
            missing.append(day.name)
            continue
        reference, bound = (latest[c].iloc[-1] for c in (REFERENCE_CONTROLLER, BOUND_CONTROLLER))
        references.append(ValidationReference.from_kpis(day, reference, bound))
    if missing:
        raise MissingReferences(store_path, missing)
    return references


@dataclass(frozen=True)
class TrainingCell:
    """One (agent, seed) training; picklable for any executor. ``options``: the trainer's options (an instance of
    its options class). ``references`` and ``progress_file`` are inputs of the run, not of the identity (the
    references are themselves a function of the validation days and the code)."""

    agent: str
    seed: int
    spec: TrainingSpec
    options: Any
    operating_point: str
    params: PlantParameters
    trainer: str
    references: tuple[ValidationReference, ...] = ()
    progress_file: str = ""
    inventory_price: str = "mean"  # the scoring's price statistic for end-of-day inventories
    # Identity only: the [training] sub-tables the agent's spec did not apply (`TrainingTable.unapplied`).
    unapplied: Mapping[str, Any] = field(default_factory=dict)

    @cached_property
    def identity(self) -> dict[str, Any]:
        return training_identity(self.agent, self.seed, training_spec_identity(self.spec, self.options, self.unapplied),
                                 self.operating_point, self.inventory_price, repr(self.params), self.trainer,
                                 code_version())

    @cached_property
    def training_hash(self) -> str:
        return identity_hash(self.identity)


def training_identity(agent: str, seed: int, spec: Mapping[str, Any], operating_point: str, inventory_price: str,
                      params: str, trainer: str, code: str) -> dict[str, Any]:
    """What a training's hash is the hash of: ``spec`` the suite's and the trainer's keys side by side with the
    sub-tables left over (`training_spec_identity`), ``params`` the plant parameters' repr, ``code`` the code
    version. The store keeps it beside the policy, so an imported policy's hash can be checked against what it
    claims to be."""
    return {
        "agent": agent,
        "seed": seed,
        "spec": dict(spec),
        "operating_point": operating_point,
        "inventory_price": inventory_price,
        "params": params,
        "trainer": trainer,
        "trainer_source": target_source_hash(trainer),
        "code": code,
    }


def training_spec_identity(spec: TrainingSpec, options: Any, unapplied: Mapping[str, Any]) -> dict[str, Any]:
    """A training's keys as its identity holds them: the identity as it was when one table held every key, so a
    training is found again under the hash it had."""
    return {**asdict(spec), **asdict(options), "agents": dict(unapplied)}


@dataclass(frozen=True)
class TrainingOutcome:
    """What a `Trainer` returns; ``interrupted`` when Ctrl-C stopped it (then nothing is stored)."""

    algo: str
    policy: bytes
    meta: Mapping[str, Any]
    curve: pd.DataFrame
    interrupted: bool = False


class Trainer(Protocol):
    """What a trained controller's registry entry names (``trainer``).

    ``options_class`` reads the trainer's keys of the ``[training]`` table (every key but `TrainingSpec`'s): a
    frozen dataclass with ``from_mapping``, as a controller's options class, whose fields are none of
    `TrainingSpec`'s. A trainer may also have ``check(spec, options)`` for what its options class cannot judge
    alone (a budget too small for its algorithm, say); the runner calls it before any cell runs.
    """

    options_class: type

    def algo(self, options: Any) -> str:
        """The name of the algorithm ``options`` train with (the plan shows it; a failed training's record keeps
        it)."""
        ...

    def validation_scenarios(self, spec: TrainingSpec) -> list[Scenario]:
        """The days a training validates on (the runner computes their references as cells)."""
        ...

    def train(self, cell: TrainingCell) -> TrainingOutcome: ...


def load_trainer(target: str) -> Trainer:
    return load_target(target)


def read_training(table: TrainingTable, agent: str, trainer: str) -> tuple[TrainingSpec, Any]:
    """``agent``'s spec and its trainer's options from the ``[training]`` table; ValueError naming the agent for a
    key or value its trainer's options class refuses."""
    spec, keys = table.for_agent(agent)
    options_class = load_trainer(trainer).options_class
    clash = sorted({f.name for f in fields(options_class)} & {f.name for f in fields(TrainingSpec)})
    if clash:
        raise ValueError(f"the options class of trainer {trainer!r} redefines the suite's [training] key(s) {clash}")
    try:
        return spec, options_class.from_mapping(keys)
    except ValueError as err:
        raise ValueError(f"[training] of {agent}: {err}") from err


def execute_training(cell: TrainingCell) -> TrainingRecord:
    """Train one policy; runs in a worker. A training error fails this training only; Ctrl-C propagates."""
    started = time.perf_counter()
    try:
        outcome = load_trainer(cell.trainer).train(cell)
    except Exception as err:
        return failed_training(cell, f"{type(err).__name__}: {err}", time.perf_counter() - started)
    if outcome.interrupted or STOP_REQUESTED.is_set():  # a policy cut short is never stored as trained
        raise KeyboardInterrupt
    return TrainingRecord(cell.training_hash, cell.agent, cell.seed, "ok", None, outcome.algo, outcome.policy,
                          dict(outcome.meta), outcome.curve, time.perf_counter() - started, cell.identity)


def failed_training(cell: TrainingCell, error: str, wall_time_s: float = 0.0) -> TrainingRecord:
    """A training that failed (its error, or what its sandbox saw: an exit, a crash, its time limit)."""
    return TrainingRecord(cell.training_hash, cell.agent, cell.seed, "failed", error,
                          load_trainer(cell.trainer).algo(cell.options), b"", {}, pd.DataFrame(), wall_time_s,
                          cell.identity)


def read_progress(path: str | Path) -> int:
    """Steps a running training has reported in its progress file (0 when none yet)."""
    try:
        return int(Path(path).read_text().strip() or 0)
    except (OSError, ValueError):
        return 0


def write_progress(path: str | Path, steps: int) -> None:
    """Report ``steps`` (replaced atomically, so a reader never sees half a number). Best effort: a worker that
    cannot reach the file (another machine of a cluster) trains on, its progress seen only when it finishes."""
    target = Path(path)
    partial = target.with_suffix(".partial")
    try:
        partial.write_text(str(int(steps)))
        partial.replace(target)
    except OSError:
        pass
