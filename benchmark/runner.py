"""Plans an experiment as cells, skips the finished ones, runs the rest and stores each as it finishes.

A run's life cycle, in phases on one executor (a local process pool or Dask): the play days' references
(``reference``, ``nominal``, ``bound``), the trainings' validation references (``validation``), the trainings
(``training``: one `benchmark.training.TrainingCell` per trained controller and seed), then the play cells
(``play``), a trained controller's cells carrying the policy their training produced. Every unit is
content-addressed, so whatever is finished (by this run or any other on the store) is skipped. `plan_run` makes
the plan without running anything (``run --dry-run`` prints it).
"""

from __future__ import annotations

import hashlib
import os
import platform
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from functools import cache, cached_property
from importlib import metadata
from pathlib import Path
from typing import Any

from benchmark.controller import (
    ControllerConfig,
    TrainedPolicy,
    check_options,
    controller_entry,
    controller_target,
    make_controller,
    target_source_hash,
)
from benchmark.episode import STOP_REQUESTED, empty_trajectory, run_episode, score_episode
from benchmark.experiment import ControllerSpec, Experiment
from benchmark.identity import code_version
from benchmark.plant import PlantParameters
from benchmark.progress import RunProgress
from benchmark.scenarios import SCENARIO_SETS, Scenario, load_price_file, resolve_scenarios
from benchmark.store import CellRecord, Store, dumps
from benchmark.training import (
    TrainingCell,
    TrainingRecord,
    ValidationReference,
    execute_training,
    load_trainer,
    read_progress,
)
from benchmark.units import STEPS_PER_DAY

REFERENCE_CONTROLLER = "steady_state"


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
            "code": code_version(),
            # What actually runs: a registered name may point anywhere, and a user's module is outside the code
            # version, so its target and source are part of the identity.
            "target": self.target,
            "target_source": target_source_hash(self.target) if self.target else "",
        }
        return hashlib.sha256(dumps(identity).encode()).hexdigest()[:24]


@cache
def _single_threaded_blas() -> object:
    """Cells run in parallel processes; a multithreaded BLAS in each fights over the cores (measured: an LMPC
    decision takes 16 ms instead of 2.2 ms on 2 loaded cores), so each worker uses one BLAS thread."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def execute_cell(cell: Cell) -> CellRecord:
    """Build the controller, play the day, score it. Runs in a worker; never raises for a controller error."""
    _single_threaded_blas()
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


def _csv_labels(specs: Sequence[str]) -> dict[str, str]:
    """A market label per user CSV of a run: its file stem, or parent/stem where two files share a stem (so two
    `prices.csv` in different folders do not give their days the same names)."""
    files = [spec for spec in specs if spec not in SCENARIO_SETS and Path(spec).is_file()]
    stems = [Path(f).stem for f in files]
    return {f: (f"{Path(f).resolve().parent.name}/{Path(f).stem}" if stems.count(Path(f).stem) > 1 else Path(f).stem)
            for f in files}


def scenarios_for(experiment: Experiment, seed: int) -> list[Scenario]:
    labels = _csv_labels(experiment.scenarios)
    scenarios: list[Scenario] = []
    for spec in experiment.scenarios:
        found = load_price_file(spec, labels[spec]) if spec in labels else resolve_scenarios(spec)
        for s in found:
            if experiment.forecast != "perfect" or s.forecast_kind != "perfect":
                s = s.with_forecast(experiment.forecast, seed)
            scenarios.append(replace(s, operating_point=experiment.operating_point))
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
    """One training cell per trained controller of the experiment and seed (its `[training]` spec, with the
    controller's own sub-table applied)."""
    progress_dir = Path(store.path).resolve().parent / "cache" / "progress"
    trainings = {}
    for spec in experiment.controllers:
        entry = controller_entry(spec.name)
        if not entry.trained:
            continue
        for seed in experiment.seeds_for(spec):
            cell = TrainingCell(spec.name, seed, experiment.training.for_agent(spec.name), experiment.operating_point,
                                params, entry.trainer)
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


# --- executors --------------------------------------------------------------------------------------------


class InlineExecutor:
    """Runs each cell in this process when it is submitted (jobs = 1: simplest to debug, no start-up cost)."""

    def submit(self, fn: Callable, arg: object) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(arg))
        except BaseException as err:
            future.set_exception(err)
        return future

    def shutdown(self) -> None:
        return None


@contextmanager
def process_pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``jobs`` spawned workers (`_worker_init`); interrupted, it stops its workers at once rather than
    let them finish work nobody will store."""
    import multiprocessing

    # spawn: torch and CasADi start threads, which fork would copy in a broken state.
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init)
    try:
        yield pool
    except BaseException:
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


@contextmanager
def make_executor(spec: str, jobs: int) -> Iterator[Any]:
    """'local' (a process pool of ``jobs`` workers) or 'dask://HOST:PORT' (a distributed.Client)."""
    if spec.startswith("dask://"):
        from distributed import Client

        client = Client(f"tcp://{spec.removeprefix('dask://')}")
        try:
            yield client
        finally:
            client.close()
    elif spec == "local":
        if jobs <= 1:
            yield InlineExecutor()
            return
        with process_pool(jobs) as pool:
            yield pool
    else:
        raise ValueError(f"unknown executor {spec!r}; use 'local' or 'dask://HOST:PORT'")


def _wait_any(futures: set, timeout: float | None = None) -> tuple[set, set]:
    """The futures done (none if ``timeout`` passes first) and the rest."""
    first = next(iter(futures))
    if type(first).__module__.startswith("distributed"):
        from distributed import wait as dask_wait

        try:
            done = dask_wait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set(), futures
        return set(done.done), set(done.not_done)
    done, pending = wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
    return done, pending


# --- the plan -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ValidationDay:
    """A training's validation day with the cells its reference (and bound, if any) come from."""

    scenario: Scenario
    reference: Cell
    bound: Cell | None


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
        roles = role_cells(experiment, replace(scenario, operating_point=training.operating_point), params, store)
        days.append(ValidationDay(roles["reference"].scenario, roles["reference"],
                                  roles.get("bound") if training.spec.bound else None))
    return days


def plan_run(experiment: Experiment, store: Store, run_id: str, params: PlantParameters | None = None) -> RunPlan:
    params = params or PlantParameters()
    trainings = plan_trainings(experiment, params, store)
    play = expand(experiment, params, store, run_id, trainings)
    scenarios = list({c.scenario.content_hash: c.scenario for c in play}.values())
    roles = {s.content_hash: role_cells(experiment, s, params, store) for s in scenarios}
    validation = {key: validation_days(experiment, t, params, store) for key, t in trainings.items()}
    plan = RunPlan(experiment, params, play, roles, trainings, validation, set(), set())
    hashes = {c.cell_hash for c in play} | {h for roles in roles.values() for h in (c.cell_hash for c in
                                                                                    roles.values())}
    hashes |= set(plan.validation_cells(list(trainings.values())))
    return replace(plan, done_cells=store.ok_cell_hashes(hashes),
                   done_trainings=store.ok_training_hashes(t.training_hash for t in trainings.values()))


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
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                    "cpus": os.cpu_count(), "processor": platform.processor()},
        "executor": executor,
        "jobs": jobs,
        "started_at": time.time(),
    }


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


@contextmanager
def _signals_stop_the_run() -> Iterator[None]:
    """Ctrl-C and a kill (SIGTERM) stop the run; finished cells are already committed.

    The handler records the request before it raises KeyboardInterrupt: CasADi's integrator and Ipopt catch the
    interrupt inside a solve and report a failed solve instead, so the runner checks the record after every cell
    and drops that cell (an interrupted cell is never stored as failed) rather than going on. Pool workers ignore
    SIGINT (`_worker_init`); the parent stops them.
    """
    def handler(signum, frame):
        STOP_REQUESTED.set()
        raise KeyboardInterrupt

    STOP_REQUESTED.clear()
    try:
        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        STOP_REQUESTED.clear()  # the run is over: later episodes in this process play normally


def _stop_if_requested() -> None:
    if STOP_REQUESTED.is_set():
        raise KeyboardInterrupt


def _worker_init() -> None:
    """Every pool worker: one BLAS thread (see `_single_threaded_blas`) and no SIGINT of its own (Ctrl-C reaches
    the whole process group; the parent decides and stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _single_threaded_blas()


def _in_flight_limit(executor: Any) -> int:
    """How many cells to hand out at once: enough to keep every worker busy, few enough to stay resumable."""
    if isinstance(executor, InlineExecutor):
        return 1  # it runs a cell at submit time: one at a time, so each is written before the next starts
    workers = getattr(executor, "_max_workers", None)
    if workers is None and hasattr(executor, "nthreads"):
        workers = sum(executor.nthreads().values())
    return 2 * max(1, workers or 1)


def _drain(items: Sequence[Any], fn: Callable, on_result: Callable[[Any], None], executor: Any,
           on_wait: Callable[[], None] | None = None, poll_s: float | None = None) -> None:
    """Hand ``items`` to the executor (a bounded number in flight, so an interrupted run loses little) and give
    each result to ``on_result`` the moment it arrives; ``on_wait`` runs every ``poll_s`` while waiting."""
    if not items:
        return
    queue = iter(items)
    limit = _in_flight_limit(executor)
    pending: set = set()
    try:
        while True:
            for item in queue:
                pending.add(executor.submit(fn, item))
                if len(pending) >= limit:
                    break
            if not pending:
                break
            done, pending = _wait_any(pending, poll_s)
            for fut in done:
                result = fut.result()
                _stop_if_requested()  # a unit whose solve swallowed Ctrl-C is not a failed one
                on_result(result)
            if on_wait is not None:
                on_wait()
    finally:
        for fut in pending:
            fut.cancel()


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

        _drain(cells, execute_cell, write, executor)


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
            meta = record.meta
            text = (f"trained {len(records)}/{len(trainings)}: {record.agent} seed {record.seed}, "
                    f"{meta.get('timesteps', 0)} steps in {record.wall_time_s / 60:.1f} min, best validation "
                    f"score {meta.get('best_capture_pct', float('nan')):.1f} % at step {meta.get('best_timesteps')}"
                    if record.status == "ok" else
                    f"training {record.agent} seed {record.seed} failed: {record.error}")
            progress.note(text)
            phase.set_done(steps_done(), f"{record.agent} seed {record.seed} {record.status}")

        _drain(trainings, execute_training, write, executor, on_wait=lambda: phase.set_done(steps_done()),
               poll_s=5.0)
    return records


def check_controllers(cells: Sequence[Cell]) -> None:
    """Check every distinct controller of the plan once, here, before any cell runs: an unknown option, a bad value
    or a target that does not import is a configuration error of the whole run, not N failed cells. A trained
    controller (no policy yet) has its options checked by its entry's options check; the others are built."""
    seen: set[str] = set()
    for cell in cells:
        key = dumps([cell.controller, cell.target, cell.options, cell.seed if cell.policy_hash else 0])
        if key in seen:
            continue
        seen.add(key)
        try:
            if cell.policy_hash is not None:
                check_options(cell.controller, cell.options)
                continue
            config = ControllerConfig(name=cell.controller, params=cell.params, options=cell.options,
                                      seed=cell.seed, store_path=cell.store_path)
            make_controller(config, cell.target or None)
        except Exception as err:
            raise ValueError(f"controller {cell.controller} ({cell.target}) with options {cell.options} cannot be "
                             f"built: {type(err).__name__}: {err}") from err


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
) -> RunSummary:
    """Run the experiment's life cycle (module docstring); ``train`` False skips trainings not yet finished (their
    play cells wait), ``play`` False stops after the trainings (`python -m benchmark train`)."""
    plan = plan_run(experiment, store, run_id, params)
    first_roles = list(next(iter(plan.roles.values())).values()) if plan.roles else []
    check_controllers([*first_roles, *plan.play])
    store.ensure_run(run_id, manifest(experiment, plan.params, jobs, executor_spec))
    hashes = {c.cell_hash for c in plan.play} if play else set()
    before = store.ok_cell_hashes(hashes)
    display = RunProgress(progress)
    interrupted, records, waiting = False, [], 0
    try:
        with _signals_stop_the_run(), make_executor(executor_spec, jobs) as executor:
            if play:
                run_roles(plan, store, run_id, executor, display)
            todo = plan.trainings_to_do() if train else []
            if todo:
                validation = plan.validation_cells(todo)
                done = store.ok_cell_hashes(validation)
                run_cells([c for h, c in validation.items() if h not in done], store, None, executor, "validation",
                          display)
                todo = [replace(t, references=_references_of(plan.validation[(t.agent, t.seed)], store))
                        for t in todo]
                records = run_trainings(todo, store, run_id, executor, display)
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
                      training_failed=sum(r.status != "ok" for r in records), waiting=waiting)


def play_cells(plan: RunPlan, store: Store, run_id: str, executor: Any, progress: RunProgress,
               finished_trainings: set[str]) -> int:
    """Play the run's cells not yet finished: a trained controller's with its policy attached, or failed at once
    when its training failed; cells whose policy is not trained yet wait (their count is returned)."""
    already = store.ok_cell_hashes(c.cell_hash for c in plan.play)
    # After the roles: a play cell that is also a role cell (eNMPC is the bound) is not computed twice.
    store.link_cells(run_id, already)
    todo, waiting = [], 0
    errors = _training_errors(plan, store)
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


def _training_errors(plan: RunPlan, store: Store) -> dict[str, str]:
    """Training hash -> error of the run's trainings stored as failed."""
    frame = store.training_status([t.training_hash for t in plan.trainings.values()])
    return dict(zip(frame["training_hash"], frame["error"], strict=True))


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
        rows.append(("training", f"{name} ({mine[0].spec.algo}, {mine[0].spec.steps} steps)", len(mine), len(todo),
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
