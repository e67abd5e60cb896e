"""The plan of a run, made before anything runs: play cells, role cells, trainings and their validation days.

`plan_run` expands an experiment into content-addressed units and marks what the store already holds;
`describe_plan` is what `run --dry-run` prints.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from functools import cache
from pathlib import Path

from benchmark.cells import Cell
from benchmark.controller import (
    controller_entry,
    controller_target,
)
from benchmark.experiment import REFERENCE_CONTROLLER, ControllerSpec, Experiment
from benchmark.identity import dumps
from benchmark.plant import PlantParameters
from benchmark.scenarios import SCENARIO_SETS, Scenario, read_price_file, resolve_scenarios
from benchmark.store import Store
from benchmark.training import (
    TrainingCell,
    load_trainer,
    read_training,
)


def _csv_labels(specs: Sequence[str]) -> dict[str, str]:
    """A market label per user CSV of a run: its file stem, or parent/stem where two files share a stem (so two
    `prices.csv` in different folders do not give their days the same names)."""
    files = [spec for spec in specs if spec not in SCENARIO_SETS and Path(spec).is_file()]
    stems = [Path(f).stem for f in files]
    return {f: (f"{Path(f).resolve().parent.name}/{Path(f).stem}" if stems.count(Path(f).stem) > 1 else Path(f).stem)
            for f in files}


@cache
def _note(text: str) -> None:
    """A note on the user's input as one plain line on stderr, once per process (a run reads its files once per
    seed): the note is about the file, so a Python warning's source line would only mislead."""
    print(f"note: {text}", file=sys.stderr)


def _price_file(spec: str, label: str) -> list[Scenario]:
    loaded = read_price_file(spec, label)
    for note in loaded.notes:
        _note(note)
    return list(loaded.scenarios)


def scenarios_for(experiment: Experiment, seed: int) -> list[Scenario]:
    labels = _csv_labels(experiment.scenarios)
    scenarios: list[Scenario] = []
    for spec in experiment.scenarios:
        found = _price_file(spec, labels[spec]) if spec in labels else resolve_scenarios(spec)
        for s in found:
            if experiment.forecast != "perfect" or s.forecast_kind != "perfect":
                s = s.with_forecast(experiment.forecast, seed)
            scenarios.append(replace(s, operating_point=experiment.operating_point,
                                     inventory_price=experiment.inventory_price))
    unique = {s.content_hash: s for s in scenarios}
    by_name: dict[str, str] = {}
    for s in unique.values():
        if by_name.setdefault(s.name, s.content_hash) != s.content_hash:
            raise ValueError(f"two different price days are both named {s.name!r} in this run: give the files "
                             "different names")
    return list(unique.values())


def expand(experiment: Experiment, params: PlantParameters, store: Store, run_id: str,
           trainings: Mapping[tuple[str, int], TrainingCell] | None = None) -> list[Cell]:
    """The play cells; a trained controller's cells hold the hash of the training (in ``trainings``, by
    controller and seed) whose policy they play."""
    cells = []
    by_seed: dict[int, list[Scenario]] = {}  # resolving sets (or parsing a user's CSV) once per seed
    for spec in experiment.controllers:
        for seed in experiment.seeds_for(spec):
            training = (trainings or {}).get((spec.name, seed))
            if seed not in by_seed:
                by_seed[seed] = scenarios_for(experiment, seed)
            for scenario in by_seed[seed]:
                cells.append(Cell(spec.name, dict(spec.options), scenario, seed, params, str(store.path), run_id,
                                  training.training_hash if training else None, target=controller_target(spec.name)))
    return cells


def plan_trainings(experiment: Experiment, params: PlantParameters, store: Store
                   ) -> dict[tuple[str, int], TrainingCell]:
    """One training cell per trained controller of the experiment and seed (its `[training]` table, with the
    controller's own sub-table applied, read by its trainer: a key the trainer refuses stops the plan)."""
    progress_dir = Path(store.path).resolve().parent / "cache" / "progress"
    trainings = {}
    for spec in experiment.controllers:
        entry = controller_entry(spec.name)
        if not entry.trained:
            continue
        training, options = read_training(experiment.training, spec.name, entry.trainer)
        for seed in experiment.seeds_for(spec):
            cell = TrainingCell(spec.name, seed, training, options, experiment.operating_point, params, entry.trainer,
                                inventory_price=experiment.inventory_price,
                                unapplied=experiment.training.unapplied(spec.name))
            trainings[(spec.name, seed)] = replace(cell, progress_file=str(progress_dir / cell.training_hash))
    return trainings


def role_cells(experiment: Experiment, scenario: Scenario, params: PlantParameters, store: Store
               ) -> dict[str, Cell]:
    """The cells a play cell on ``scenario`` is scored against, by role.

    reference: the experiment's reference (the steady state at the scenario's operating point); nominal: the
    steady state at the seed's nominal point (for savings_vs_nominal_pct); bound: the perfect-information
    controller on the same day with a perfect forecast, whatever forecast the play cells see.
    """
    def cell(spec: ControllerSpec, s: Scenario) -> Cell:
        return Cell(spec.name, dict(spec.options), s, 0, params, str(store.path), None,
                    target=controller_target(spec.name))

    roles = {
        "reference": cell(experiment.reference, scenario),
        "nominal": cell(ControllerSpec(REFERENCE_CONTROLLER), replace(scenario, operating_point="nominal")),
    }
    if experiment.bound is not None:
        roles["bound"] = cell(experiment.bound, scenario.with_forecast("perfect"))
    return roles


@dataclass(frozen=True)
class ValidationDay:
    """A training's validation day with the cells its reference (and bound, if any) come from."""

    reference: Cell
    bound: Cell | None

    @property
    def scenario(self) -> Scenario:
        return self.reference.scenario


@dataclass(frozen=True)
class RunPlan:
    """Everything a run will compute, before it computes anything (``done_*``: finished in the store already)."""

    experiment: Experiment
    params: PlantParameters
    play: list[Cell]
    roles: dict[str, dict[str, Cell]]  # play day's scenario hash -> role -> cell
    trainings: dict[tuple[str, int], TrainingCell]
    validation: dict[tuple[str, int], list[ValidationDay]]  # per training
    done_cells: set[str]
    done_trainings: set[str]

    def role_phase(self, role: str) -> dict[str, Cell]:
        return {c.cell_hash: c for roles in self.roles.values() for r, c in roles.items() if r == role}

    def trainings_to_do(self) -> list[TrainingCell]:
        return [t for t in self.trainings.values() if t.training_hash not in self.done_trainings]

    def validation_cells(self, trainings: Sequence[TrainingCell]) -> dict[str, Cell]:
        days = [d for t in trainings for d in self.validation[(t.agent, t.seed)]]
        return {c.cell_hash: c for d in days for c in (d.reference, d.bound) if c is not None}


def validation_days(experiment: Experiment, training: TrainingCell, params: PlantParameters, store: Store
                    ) -> list[ValidationDay]:
    """The training's validation days (its trainer says which) with their reference and bound cells: the
    experiment's reference and bound controllers, like a play day's, so those cells are shared with any run that
    plays the same day."""
    days = []
    for scenario in load_trainer(training.trainer).validation_scenarios(training.spec):
        day = replace(scenario, operating_point=training.operating_point, inventory_price=training.inventory_price)
        roles = role_cells(experiment, day, params, store)
        days.append(ValidationDay(roles["reference"], roles.get("bound") if training.spec.bound else None))
    return days


def plan_run(experiment: Experiment, store: Store, run_id: str, params: PlantParameters | None = None) -> RunPlan:
    params = params or PlantParameters()
    trainings = plan_trainings(experiment, params, store)
    play = expand(experiment, params, store, run_id, trainings)
    scenarios = list({c.scenario.content_hash: c.scenario for c in play}.values())
    roles = {s.content_hash: role_cells(experiment, s, params, store) for s in scenarios}
    # The seeds of one training spec validate alike: one list of validation days for all of them.
    shared: dict[tuple[str, str, str], list[ValidationDay]] = {}
    validation = {}
    for key, t in trainings.items():
        alike = (t.trainer, dumps(asdict(t.spec)), t.operating_point)
        if alike not in shared:
            shared[alike] = validation_days(experiment, t, params, store)
        validation[key] = shared[alike]
    plan = RunPlan(experiment, params, play, roles, trainings, validation, set(), set())
    hashes = {c.cell_hash for c in play} | {h for roles in roles.values() for h in (c.cell_hash for c in
                                                                                    roles.values())}
    hashes |= set(plan.validation_cells(list(trainings.values())))
    return replace(plan, done_cells=store.ok_cell_hashes(hashes),
                   done_trainings=store.ok_training_hashes(t.training_hash for t in trainings.values()))


def describe_plan(plan: RunPlan, store: Store, jobs: int) -> str:
    """What ``run --dry-run`` prints: cells by phase and controller, cached or to do, trainings, and a time
    estimate from the store's timings of earlier cells and trainings where there are any."""
    cell_times = store.cell_wall_times()
    per_cell = cell_times.groupby("controller")["wall_time_s"].median().to_dict() if len(cell_times) else {}
    train_times = store.training_wall_times()
    per_step = ((train_times["wall_time_s"] / train_times["steps"]).groupby(train_times["controller"]).median()
                .to_dict() if len(train_times) else {})
    rows: list[tuple[str, str, int, int, float | None]] = []
    unknown: set[str] = set()

    def add(phase: str, cells: Sequence[Cell]) -> None:
        for name in sorted({c.controller for c in cells}):
            mine = [c for c in cells if c.controller == name]
            todo = [c for c in mine if c.cell_hash not in plan.done_cells]
            if todo and name not in per_cell:
                unknown.add(name)
            rows.append((phase, name, len(mine), len(todo), len(todo) * per_cell[name] if name in per_cell else None))

    for role in ("reference", "nominal", "bound"):
        add(role, list(plan.role_phase(role).values()))
    todo_trainings = plan.trainings_to_do()
    add("validation", list(plan.validation_cells(todo_trainings).values()))
    lines = [f"plan of run {plan.play[0].run_id if plan.play else '?'}: {len(plan.play)} play cells, "
             f"{len(plan.trainings)} trainings"]
    for name in sorted({t.agent for t in plan.trainings.values()}):
        mine = [t for t in plan.trainings.values() if t.agent == name]
        todo = [t for t in mine if t.training_hash not in plan.done_trainings]
        steps = sum(t.spec.steps for t in todo)
        if todo and name not in per_step:
            unknown.add(f"{name} training")
        algo = load_trainer(mine[0].trainer).algo(mine[0].options)
        rows.append(("training", f"{name} ({algo}, {mine[0].spec.steps} steps)", len(mine), len(todo),
                     steps * per_step[name] if name in per_step else None))
    shared = {h for roles in plan.roles.values() for h in (c.cell_hash for c in roles.values())}
    add("play", [c for c in plan.play if c.cell_hash not in shared])  # a play cell that is a role cell runs once
    lines.append(f"{'phase':11s} {'controller':34s} {'planned':>8s} {'cached':>7s} {'to do':>6s} {'est. (min)':>11s}")
    for phase, name, planned, todo, seconds in rows:
        est = "?" if seconds is None else f"{seconds / 60:.1f}"
        lines.append(f"{phase:11s} {name:34s} {planned:8d} {planned - todo:7d} {todo:6d} {est:>11s}")
    known = [r[4] for r in rows if r[4] is not None]
    workers = max(1, jobs)
    if not known and unknown:
        estimate = "none: the store has no timings of these controllers yet"
    else:
        estimate = f"≈{sum(known) / 60 / workers:.1f} min on {workers} worker(s) from stored timings"
        if unknown:
            estimate += f" (no stored timing for {', '.join(sorted(unknown))}: not counted)"
    lines.append(f"estimate: {estimate}")
    return "\n".join(lines)

