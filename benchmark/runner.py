"""Expands an experiment into cells, skips the finished ones, runs the rest and stores each as it finishes."""

from __future__ import annotations

import hashlib
import os
import platform
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from functools import cache, cached_property
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

from benchmark.controller import ControllerConfig, controller_target, make_controller, target_source_hash
from benchmark.episode import STEPS_PER_DAY, STOP_REQUESTED, empty_trajectory, run_episode, score_episode
from benchmark.experiment import ControllerSpec, Experiment
from benchmark.plant import PlantParameters
from benchmark.scenarios import SCENARIO_SETS, Scenario, load_price_file, resolve_scenarios
from benchmark.store import CellRecord, Store, dumps

REFERENCE_CONTROLLER = "steady_state"
_PACKAGES = ("benchmark", "baselines", "agents")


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
    policy_hash: str | None = None
    # Resolved in the parent: a worker process knows only the built-in registry, not run-time registrations.
    target: str = ""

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
def code_version() -> str:
    """Hash of the suite's source: any code change makes new cells, so cached results are never stale."""
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@cache
def _single_threaded_blas() -> object:
    """Cells run in parallel processes; a multithreaded BLAS in each fights over the cores (measured: an LMPC
    decision takes 16 ms instead of 2.2 ms on 2 loaded cores), so each worker uses one BLAS thread."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def execute_cell(cell: Cell) -> CellRecord:
    """Build the controller, play the day, score it. Runs in a worker; never raises for a controller error."""
    _single_threaded_blas()
    config = ControllerConfig(
        name=cell.controller, params=cell.params, options=cell.options, seed=cell.seed,
        store_path=cell.store_path, run_id=cell.run_id,
    )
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


def expand(experiment: Experiment, params: PlantParameters, store: Store, run_id: str) -> list[Cell]:
    cells = []
    by_seed: dict[int, list[Scenario]] = {}  # resolving sets (or parsing a user's CSV) once per seed
    for spec in experiment.controllers:
        for seed in experiment.seeds_for(spec):
            policy_hash = _policy_hash(store, run_id, spec, seed)
            if seed not in by_seed:
                by_seed[seed] = scenarios_for(experiment, seed)
            for scenario in by_seed[seed]:
                cells.append(Cell(spec.name, dict(spec.options), scenario, seed, params, str(store.path), run_id,
                                  policy_hash, target=controller_target(spec.name)))
    return cells


def _policy_hash(store: Store, run_id: str, spec: ControllerSpec, seed: int) -> str | None:
    stored = store.load_policy(run_id, spec.name, seed)
    return hashlib.sha256(stored[1]).hexdigest()[:16] if stored else None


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


def _wait_any(futures: set) -> tuple[set, set]:
    first = next(iter(futures))
    if type(first).__module__.startswith("distributed"):
        from distributed import wait as dask_wait

        done = dask_wait(list(futures), return_when="FIRST_COMPLETED")
        return set(done.done), set(done.not_done)
    done, pending = wait(futures, return_when=FIRST_COMPLETED)
    return done, pending


# --- the run ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunSummary:
    run_id: str
    total: int
    finished: int
    computed: int
    failed: int
    interrupted: bool = False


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


class LogProgress:
    """Progress for a log (stderr not a terminal): one line at most every ``every_s`` seconds, and the last."""

    def __init__(self, desc: str, total: int, every_s: float = 30.0) -> None:
        self.desc, self.total, self.every_s = desc, total, every_s
        self.done = 0
        self.started = self.last = time.perf_counter()

    def update(self, last_cell: str) -> None:
        self.done += 1
        now = time.perf_counter()
        if now - self.last < self.every_s and self.done < self.total:
            return
        self.last = now
        elapsed = now - self.started
        eta = elapsed / self.done * (self.total - self.done)
        print(f"{self.desc}: {self.done}/{self.total} cells, {elapsed / 60:.1f} min elapsed, ≈{eta / 60:.1f} min "
              f"left (last: {last_cell})", file=sys.stderr, flush=True)


def run_cells(cells: Sequence[Cell], store: Store, run_id: str | None, executor: Any, desc: str,
              progress: bool | None = None) -> None:
    """Hand cells to the executor and write each result the moment it arrives."""
    if not cells:
        return
    queue = iter(cells)
    limit = _in_flight_limit(executor)
    pending: set = set()
    bar = tqdm(total=len(cells), desc=desc, unit="cell", disable=progress is False if progress is not None
               else None, file=sys.stderr)
    log = LogProgress(desc, len(cells)) if bar.disable and progress is None else None
    try:
        while True:
            for cell in queue:
                pending.add(executor.submit(execute_cell, cell))
                if len(pending) >= limit:
                    break
            if not pending:
                break
            done, pending = _wait_any(pending)
            for fut in done:
                record: CellRecord = fut.result()
                _stop_if_requested()  # a cell whose solve swallowed Ctrl-C is not a failed cell
                store.write_cell(record, run_id)
                bar.update(1)
                last = f"{record.controller} {record.scenario} {record.status}"
                bar.set_postfix_str(last)
                if log is not None:
                    log.update(last)
    finally:
        bar.close()
        for fut in pending:
            fut.cancel()


def run_roles(experiment: Experiment, scenarios: Sequence[Scenario], params: PlantParameters, store: Store,
              run_id: str, executor: Any, progress: bool | None = None) -> None:
    """Compute (or find cached) every scenario's reference, nominal and bound cell and link them to the run.

    Role cells belong to no run, so every run that plays a day shares them. The reference must succeed (nothing
    can be scored without it); a failed bound only leaves capture empty on that day.
    """
    by_scenario = {s.content_hash: role_cells(experiment, s, params, store) for s in scenarios}
    for phase in ("reference", "nominal", "bound"):
        cells = {c.cell_hash: c for roles in by_scenario.values() for r, c in roles.items() if r == phase}
        done = store.ok_cell_hashes(cells)
        run_cells([c for h, c in cells.items() if h not in done], store, None, executor, phase, progress)
    store.link_references(run_id, [(h, role, c.cell_hash) for h, roles in by_scenario.items()
                                   for role, c in roles.items()])
    reference_hashes = [roles["reference"].cell_hash for roles in by_scenario.values()]
    table = store.cells(hashes=reference_hashes)
    failed = table[table["status"] != "ok"]
    missing = len(set(reference_hashes)) - int((table["status"] == "ok").sum())
    if missing:
        detail = f"{failed['scenario'].iloc[0]}: {failed['error'].iloc[0]}" if len(failed) else "not computed"
        raise RuntimeError(f"the reference ({experiment.reference.name}) failed on {missing} scenario(s); {detail}")


def check_controllers(cells: Sequence[Cell]) -> None:
    """Build every distinct controller of the plan once, here, before any cell runs: an unknown option, a bad value
    or a target that does not import is a configuration error of the whole run, not N failed cells."""
    seen: set[str] = set()
    for cell in cells:
        key = dumps([cell.controller, cell.target, cell.options, cell.seed if cell.policy_hash else 0])
        if key in seen:
            continue
        seen.add(key)
        config = ControllerConfig(name=cell.controller, params=cell.params, options=cell.options, seed=cell.seed,
                                  store_path=cell.store_path, run_id=cell.run_id)
        try:
            make_controller(config, cell.target or None)
        except Exception as err:
            raise ValueError(f"controller {cell.controller} ({cell.target}) with options {cell.options} cannot be "
                             f"built: {type(err).__name__}: {err}") from err


def run_experiment(
    experiment: Experiment,
    store: Store,
    run_id: str,
    jobs: int = 1,
    executor_spec: str = "local",
    params: PlantParameters | None = None,
    progress: bool | None = None,
) -> RunSummary:
    params = params or PlantParameters()
    cells = expand(experiment, params, store, run_id)
    first_day = cells[0].scenario if cells else None
    roles = list(role_cells(experiment, first_day, params, store).values()) if first_day else []
    check_controllers([*roles, *cells])
    store.ensure_run(run_id, manifest(experiment, params, jobs, executor_spec))
    hashes = {c.cell_hash for c in cells}
    before = store.ok_cell_hashes(hashes)
    interrupted = False
    try:
        with _signals_stop_the_run(), make_executor(executor_spec, jobs) as executor:
            scenarios = list({c.scenario.content_hash: c.scenario for c in cells}.values())
            run_roles(experiment, scenarios, params, store, run_id, executor, progress)
            # After the roles: a play cell that is also a role cell (eNMPC is the bound) is not computed twice.
            already = store.ok_cell_hashes(hashes)
            store.link_cells(run_id, already)
            todo = [c for c in cells if c.cell_hash not in already]
            run_cells(todo, store, run_id, executor, run_id, progress)
    except KeyboardInterrupt:
        interrupted = True
    table = store.cells(run_id)
    table = table[table["cell_hash"].isin(hashes)]
    finished = int((table["status"] == "ok").sum())
    failed = int((table["status"] != "ok").sum())
    return RunSummary(run_id, len(hashes), finished, finished + failed - len(before), failed, interrupted)
