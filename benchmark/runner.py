"""Runs an experiment: its plan (`benchmark.plan`) phase by phase, each result stored the moment it arrives.

A run's life cycle, in phases on one executor (a local process pool or Dask): the play days' references
(``reference``, ``nominal``, ``bound``), the trainings' validation references (``validation``), the trainings
(``training``: one `benchmark.training.TrainingCell` per trained controller and seed), then the play cells
(``play``), a trained controller's cells carrying the policy their training produced. Every unit is
content-addressed, so whatever is finished (by this run or any other on the store) is skipped. `plan_run` makes
the plan without running anything (``run --dry-run`` prints it).
"""

from __future__ import annotations

import importlib.util
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import Any

from benchmark.cells import Cell, execute_cell, failed_record
from benchmark.controller import (
    ControllerConfig,
    check_options,
    make_controller,
)
from benchmark.executors import TimeLimits, drain, make_executor, signals_stop_the_run
from benchmark.experiment import Experiment
from benchmark.identity import code_version, dumps
from benchmark.plan import RunPlan, ValidationDay, plan_run
from benchmark.plant import PlantParameters
from benchmark.progress import RunProgress
from benchmark.records import CellRecord, TrainedPolicy, TrainingRecord
from benchmark.store import Store
from benchmark.training import (
    TrainingCell,
    ValidationReference,
    execute_training,
    failed_training,
    load_trainer,
    read_progress,
)


@dataclass(frozen=True)
class RunSummary:
    run_id: str
    total: int
    finished: int
    computed: int
    failed: int
    interrupted: bool = False
    trainings: int = 0  # the run's trainings
    trained: int = 0  # of them, trained now
    training_failed: int = 0
    waiting: int = 0  # play cells not played because their policy is not trained (--no-train)
    phases: tuple[tuple[str, float], ...] = ()  # (phase, wall seconds) in the order they ran
    wall_time_s: float = 0.0
    peak_worker_rss_mb: float | None = None  # the largest resident set of a worker (None: not measurable here)


def manifest(experiment: Experiment, params: PlantParameters, jobs: int, executor: str) -> dict[str, Any]:
    versions = {}
    for pkg in ("asu-dr-bench", "numpy", "scipy", "pandas", "casadi", "pyomo", "cvxpy", "piqp", "torch",
                "stable-baselines3", "gymnasium", "dask", "distributed"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "experiment": asdict(experiment),
        "plant_parameters": repr(params),
        "code_version": code_version(),
        "git": _git_revision(),
        "versions": versions,
        "solvers": {"casadi_ipopt": "bundled with casadi (MUMPS)", "pyomo_ipopt": _ipopt_version()},
        "machine": machine(),
        "executor": executor,
        "jobs": jobs,
        "started_at": time.time(),
    }


def machine() -> dict[str, Any]:
    """What a run's numbers depend on beyond the code: the CPU model and its vector extensions (the RL rows differed
    between two machines of one kind, one with AVX-512), and the kernels torch dispatches to on it."""
    cpu_model, flags = platform.processor(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                cpu_model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    return {"platform": platform.platform(), "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "processor": platform.processor(), "cpu_model": cpu_model,
            "simd": sorted(f for f in flags if f in ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")),
            "torch_cpu_capability": _torch_cpu_capability()}


def _torch_cpu_capability() -> str | None:
    if importlib.util.find_spec("torch") is None:
        return None
    import torch

    return str(torch.backends.cpu.get_cpu_capability())


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True,
                               timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode != 0:
        return None
    return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def _ipopt_version() -> str | None:
    exe = Path(sys.prefix) / "bin" / "ipopt"
    try:
        out = subprocess.run([str(exe), "-v"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip().splitlines()[0] if out.stdout.strip() else None


def run_cells(cells: Sequence[Cell], store: Store, run_id: str | None, executor: Any, desc: str,
              progress: RunProgress | None = None) -> None:
    """Run play or role cells and write each result the moment it arrives."""
    if not cells:
        return
    progress = progress or RunProgress(False)

    with progress.phase(desc, len(cells)) as phase:
        def write(record: CellRecord) -> None:
            store.write_cell(record, run_id)
            phase.advance(1, f"{record.controller} {record.scenario} {record.status}")

        # Polled while waiting, so a log shows the phase alive even when no cell finishes for minutes.
        drain(cells, execute_cell, write, executor, failed_record, on_wait=lambda: phase.set_done(phase.done),
              poll_s=5.0)


def run_trainings(trainings: Sequence[TrainingCell], store: Store, run_id: str | None, executor: Any,
                  progress: RunProgress) -> list[TrainingRecord]:
    """Run training cells, write each (with its learning curve and shipped policy) as it arrives; the phase's
    progress is training steps summed over the workers' progress files."""
    records: list[TrainingRecord] = []
    if not trainings:
        return records
    for t in trainings:
        Path(t.progress_file).parent.mkdir(parents=True, exist_ok=True)
        Path(t.progress_file).unlink(missing_ok=True)
    finished: set[str] = set()
    files = {t.training_hash: t.progress_file for t in trainings}
    with progress.phase("training", sum(t.spec.steps for t in trainings), unit="step") as phase:
        def steps_done() -> int:
            return sum(t.spec.steps if t.training_hash in finished else read_progress(t.progress_file)
                       for t in trainings)

        def write(record: TrainingRecord) -> None:
            store.write_training(record, run_id)
            records.append(record)
            finished.add(record.training_hash)
            Path(files[record.training_hash]).unlink(missing_ok=True)
            progress.note(_training_line(record, len(records), len(trainings)))
            phase.set_done(steps_done(), f"{record.agent} seed {record.seed} {record.status}")

        drain(trainings, execute_training, write, executor, failed_training,
              on_wait=lambda: phase.set_done(steps_done()), poll_s=5.0)
    return records


def _training_line(record: TrainingRecord, done: int, total: int) -> str:
    if record.status != "ok":
        return f"training {record.agent} seed {record.seed} failed: {record.error}"
    meta = record.meta
    return (f"trained {done}/{total}: {record.agent} seed {record.seed}, {meta.get('timesteps', 0)} steps in "
            f"{record.wall_time_s / 60:.1f} min, best validation score "
            f"{meta.get('best_capture_pct', float('nan')):.1f} % at step {meta.get('best_timesteps')}")


def check_controllers(cells: Sequence[Cell], build: bool = True) -> None:
    """Check every distinct controller of the plan once, here, before any cell runs: an unknown option, a bad value
    or a target that does not import is a configuration error of the whole run, not N failed cells. Every
    controller's options are read with its entry's options class; then (``build``) each that needs no policy is
    built, which also judges what only the plant can (an LMPC setpoint outside the product range) and checks a
    controller registered without an options class."""
    seen: set[str] = set()
    for cell in cells:
        key = dumps([cell.controller, cell.target, cell.options])
        if key in seen:
            continue
        seen.add(key)
        try:
            check_options(cell.controller, cell.options)
        except Exception as err:
            raise ValueError(f"controller {cell.controller}: {err}") from err
        if not build or cell.policy_hash is not None:
            continue
        try:
            config = ControllerConfig(name=cell.controller, params=cell.params, options=cell.options,
                                      seed=cell.seed, store_path=cell.store_path)
            make_controller(config, cell.target or None)
        except Exception as err:
            raise ValueError(f"controller {cell.controller} ({cell.target}) with options {cell.options} cannot be "
                             f"built: {type(err).__name__}: {err}") from err


def check_trainings(trainings: Sequence[TrainingCell]) -> None:
    """Check every distinct training once, before any cell runs, with its trainer's ``check`` (if it has one): an
    unknown algorithm or a budget that cannot train must not surface only after the reference and validation
    cells (the trainer's options class has read its keys already, when the run was planned)."""
    seen: set[str] = set()
    for t in trainings:
        key = dumps([t.trainer, asdict(t.spec), asdict(t.options)])
        if key in seen:
            continue
        seen.add(key)
        check = getattr(load_trainer(t.trainer), "check", None)
        if check is None:
            continue
        try:
            check(t.spec, t.options)
        except Exception as err:
            raise ValueError(f"[training] of {t.agent}: {err}") from err


def check_plan(plan: RunPlan, build: bool = True) -> None:
    """Every controller of the plan (`check_controllers`; the roles of one day stand for every day's) and every
    training (`check_trainings`), before anything runs."""
    first_roles = list(next(iter(plan.roles.values())).values()) if plan.roles else []
    check_controllers([*first_roles, *plan.play], build)
    check_trainings(list(plan.trainings.values()))


def run_roles(plan: RunPlan, store: Store, run_id: str, executor: Any, progress: RunProgress) -> None:
    """Compute (or find cached) every play day's reference, nominal and bound cell and link them to the run.

    Role cells belong to no run, so every run that plays a day shares them. The reference must succeed (nothing
    can be scored without it); a failed bound only leaves capture empty on that day.
    """
    for phase in ("reference", "nominal", "bound"):
        cells = plan.role_phase(phase)
        done = store.ok_cell_hashes(cells)
        run_cells([c for h, c in cells.items() if h not in done], store, None, executor, phase, progress)
    store.link_references(run_id, [(h, role, c.cell_hash) for h, roles in plan.roles.items()
                                   for role, c in roles.items()])
    reference_hashes = [roles["reference"].cell_hash for roles in plan.roles.values()]
    table = store.cells(hashes=reference_hashes)
    failed = table[table["status"] != "ok"]
    missing = len(set(reference_hashes)) - int((table["status"] == "ok").sum())
    if missing:
        detail = f"{failed['scenario'].iloc[0]}: {failed['error'].iloc[0]}" if len(failed) else "not computed"
        raise RuntimeError(f"the reference ({plan.experiment.reference.name}) failed on {missing} scenario(s); "
                           f"{detail}")


def _references_of(days: Sequence[ValidationDay], store: Store) -> tuple[ValidationReference, ...]:
    """A training's validation references from its stored reference and bound cells (the reference must have
    succeeded; a failed bound leaves that day without capture)."""
    hashes = [c.cell_hash for d in days for c in (d.reference, d.bound) if c is not None]
    table = store.cells(hashes=hashes).set_index("cell_hash")
    references = []
    for day in days:
        if day.reference.cell_hash not in table.index or table.at[day.reference.cell_hash, "status"] != "ok":
            raise RuntimeError(f"the validation reference ({day.reference.controller}) failed on "
                               f"{day.scenario.name}; training needs it")
        bound = None
        if day.bound is not None and day.bound.cell_hash in table.index:
            row = table.loc[day.bound.cell_hash]
            bound = row if row["status"] == "ok" else None
        references.append(ValidationReference.from_kpis(day.scenario, table.loc[day.reference.cell_hash], bound))
    return tuple(references)


def train_policies(plan: RunPlan, store: Store, run_id: str, executor: Any, progress: RunProgress
                   ) -> list[TrainingRecord]:
    """The validation and training phases: the trainings not yet finished, after their validation days'
    reference and bound cells."""
    todo = plan.trainings_to_do()
    if not todo:
        return []
    validation = plan.validation_cells(todo)
    done = store.ok_cell_hashes(validation)
    run_cells([c for h, c in validation.items() if h not in done], store, None, executor, "validation", progress)
    # Trainings that share their validation days share one read of those days' references.
    references: dict[tuple[str, ...], tuple[ValidationReference, ...]] = {}
    for i, t in enumerate(todo):
        days = plan.validation[(t.agent, t.seed)]
        key = tuple(d.reference.cell_hash for d in days)
        if key not in references:
            references[key] = _references_of(days, store)
        todo[i] = replace(t, references=references[key])
    return run_trainings(todo, store, run_id, executor, progress)


def run_experiment(
    experiment: Experiment,
    store: Store,
    run_id: str,
    jobs: int = 1,
    executor_spec: str = "local",
    params: PlantParameters | None = None,
    progress: bool | None = None,
    train: bool = True,
    play: bool = True,
    limits: TimeLimits | None = None,
) -> RunSummary:
    """Run the experiment's life cycle (module docstring); ``train`` False skips trainings not yet finished (their
    play cells wait), ``play`` False stops after the trainings (`python -m benchmark train`). ``executor_spec``
    "local" plays every unit in a sandboxed worker process (``limits``: their time limits), "inline" in this
    process."""
    plan = plan_run(experiment, store, run_id, params)
    check_plan(plan)
    store.ensure_run(run_id, manifest(experiment, plan.params, jobs, executor_spec))
    hashes = {c.cell_hash for c in plan.play} if play else set()
    before = store.ok_cell_hashes(hashes)
    display = RunProgress(progress)
    interrupted, records, waiting = False, [], 0
    try:
        with signals_stop_the_run(), make_executor(executor_spec, jobs, limits) as executor:
            if play:
                run_roles(plan, store, run_id, executor, display)
            records = train_policies(plan, store, run_id, executor, display) if train else []
            finished = store.ok_training_hashes(t.training_hash for t in plan.trainings.values())
            store.link_trainings(run_id, [(t.agent, t.seed, t.training_hash) for t in plan.trainings.values()
                                          if t.training_hash in finished])
            if play:
                waiting = play_cells(plan, store, run_id, executor, display, finished)
    except KeyboardInterrupt:
        interrupted = True
    table = store.cells(run_id)
    table = table[table["cell_hash"].isin(hashes)]
    ok = int((table["status"] == "ok").sum())
    failed = int((table["status"] != "ok").sum())
    return RunSummary(run_id, len(hashes), ok, ok + failed - len(before), failed, interrupted,
                      trainings=len(plan.trainings), trained=sum(r.status == "ok" for r in records),
                      training_failed=sum(r.status != "ok" for r in records), waiting=waiting,
                      phases=tuple(display.durations.items()), wall_time_s=display.elapsed(),
                      peak_worker_rss_mb=peak_worker_rss_mb(executor_spec))


def peak_worker_rss_mb(executor_spec: str) -> float | None:
    """The peak resident memory of the largest worker [MB]: of this process's finished child processes for the
    local pool (the kernel keeps each child's high-water mark), of this process itself inline; a Dask cluster's
    workers are elsewhere (None)."""
    who = {"local": resource.RUSAGE_CHILDREN, "inline": resource.RUSAGE_SELF}.get(executor_spec)
    if who is None:
        return None
    return resource.getrusage(who).ru_maxrss / 1024  # Linux reports kB


def play_cells(plan: RunPlan, store: Store, run_id: str, executor: Any, progress: RunProgress,
               finished_trainings: set[str]) -> int:
    """Play the run's cells not yet finished: a trained controller's with its policy attached, or failed at once
    when its training failed; cells whose policy is not trained yet wait (their count is returned)."""
    already = store.ok_cell_hashes(c.cell_hash for c in plan.play)
    # After the roles: a play cell that is also a role cell (eNMPC is the bound) is not computed twice.
    store.link_cells(run_id, already)
    todo, waiting = [], 0
    errors = store.failed_trainings(t.training_hash for t in plan.trainings.values())
    policies: dict[str, TrainedPolicy | None] = {}
    for cell in plan.play:
        if cell.cell_hash in already:
            continue
        if cell.policy_hash is None:
            todo.append(cell)
        elif cell.policy_hash in finished_trainings:
            if cell.policy_hash not in policies:
                policies[cell.policy_hash] = store.trained_policy(cell.policy_hash)
            todo.append(replace(cell, policy=policies[cell.policy_hash]))
        elif cell.policy_hash in errors:
            store.write_cell(failed_record(cell, f"training failed: {errors[cell.policy_hash]}"), run_id)
        else:
            waiting += 1
    if waiting:
        progress.note(f"{waiting} cell(s) wait for policies not trained yet (--no-train): run again to train them")
    run_cells(todo, store, run_id, executor, "play", progress)
    return waiting



