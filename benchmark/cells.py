"""A cell, the unit of play: one (controller, scenario, seed), content-addressed, and how a worker plays it."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from benchmark.controller import ControllerConfig, make_controller, target_source_hash
from benchmark.episode import empty_trajectory, run_episode, score_episode
from benchmark.identity import content_hash
from benchmark.plant import PlantParameters
from benchmark.records import CellRecord, TrainedPolicy
from benchmark.scenarios import Scenario
from benchmark.units import STEPS_PER_DAY


@dataclass(frozen=True)
class Cell:
    """One (controller, scenario, seed) unit of work; picklable so it can go to any executor."""

    controller: str
    options: dict[str, Any]
    scenario: Scenario
    seed: int
    params: PlantParameters
    store_path: str
    run_id: str | None
    policy_hash: str | None = None  # the training hash of a trained controller's policy
    # Resolved in the parent: a worker process knows only the built-in registry, not run-time registrations.
    target: str = ""
    policy: TrainedPolicy | None = field(default=None, compare=False)  # attached after training; not identity

    @cached_property
    def cell_hash(self) -> str:
        identity = {
            "controller": self.controller,
            "options": self.options,
            "scenario": self.scenario.content_hash,
            "seed": self.seed,
            "params": repr(self.params),
            "policy": self.policy_hash,
            # What actually runs: a registered name may point anywhere, and a user's module is outside the code
            # version, so its target and source are part of the identity.
            "target": self.target,
            "target_source": target_source_hash(self.target) if self.target else "",
        }
        return content_hash(identity)


def execute_cell(cell: Cell) -> CellRecord:
    """Build the controller, play the day, score it. Runs in a worker; never raises for a controller error."""
    config = ControllerConfig(name=cell.controller, params=cell.params, options=cell.options, seed=cell.seed,
                              store_path=cell.store_path, policy=cell.policy)
    started = time.perf_counter()
    try:
        controller = make_controller(config, cell.target or None)
    except Exception as err:  # a controller that cannot be built fails its cell only
        error = f"building controller: {type(err).__name__}: {err}"
        return _record(cell, "failed", error, empty_trajectory(), {}, started)
    result = run_episode(controller, cell.scenario, cell.params)
    complete = result.status == "ok" and len(result.trajectory) == STEPS_PER_DAY
    kpis = score_episode(result.trajectory, cell.scenario, cell.params) if complete else {}
    return _record(cell, result.status, result.error, result.trajectory, kpis, started)


def failed_record(cell: Cell, error: str) -> CellRecord:
    """A cell that could not be played at all (say, its policy's training failed)."""
    return _record(cell, "failed", error, empty_trajectory(), {}, time.perf_counter())


def _record(cell: Cell, status: str, error: str | None, trajectory, kpis: dict, started: float) -> CellRecord:
    return CellRecord(
        cell_hash=cell.cell_hash,
        controller=cell.controller,
        scenario=cell.scenario.name,
        scenario_hash=cell.scenario.content_hash,
        seed=cell.seed,
        config={"options": cell.options, "forecast": cell.scenario.forecast_kind, "policy": cell.policy_hash},
        status=status,
        error=error,
        wall_time_s=time.perf_counter() - started,
        kpis=kpis,
        trajectory=trajectory,
    )

