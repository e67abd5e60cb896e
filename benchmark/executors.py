"""Executors of a run (in-process, a local process pool, a Dask cluster) and the loop that feeds them.

`drain` hands units of work (cells, trainings) to any of them with a bounded number in flight, so an interrupted
run loses little, and gives each result to the caller the moment it arrives; a unit that fails in any way (see
`benchmark.sandbox` for the local pool) becomes a failed result of that unit alone. Ctrl-C and SIGTERM stop a run
(`signals_stop_the_run`); pool workers leave the interrupt to the parent, which stops them.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from threadpoolctl import threadpool_limits

from benchmark.sandbox import SandboxPool, failure_reason
from benchmark.stop import STOP_REQUESTED
from benchmark.training import TrainingCell


@dataclass(frozen=True)
class TimeLimits:
    """Wall-time limits of the units of work in the local pool; a unit past its limit is stopped and fails.

    ``cell_s``: 1 800 s for a play or reference cell (None or 0: no limit): several times the slowest built-in
    cell, an eNMPC day, on an oversubscribed machine, and a stuck cell costs at most half an hour.
    ``training_s_per_step``: a training may take 0.2 s per step of its budget (at least ``cell_s``), four to ten
    times what the slowest, an RL-LMPC training, takes a step. The timings are in docs/findings.md.
    """

    cell_s: float | None = 1800.0
    training_s_per_step: float | None = 0.2

    def __post_init__(self) -> None:
        for name in ("cell_s", "training_s_per_step"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float) and value >= 0):
                raise ValueError(f"time limit {name} must be a number of seconds >= 0, got {value!r}")

    def for_unit(self, unit: object) -> float | None:
        cell = self.cell_s or None
        if isinstance(unit, TrainingCell):
            if not self.training_s_per_step:
                return None
            return max(cell or 0.0, self.training_s_per_step * unit.spec.steps)
        return cell


class InlineExecutor:
    """Runs each unit in this process when it is submitted (``--executor inline``: simplest to debug, no start-up
    cost, but no sandbox: a controller that exits or crashes ends the run, and there is no time limit)."""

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
def sandbox_pool(jobs: int, limits: TimeLimits) -> Iterator[SandboxPool]:
    """A `SandboxPool` of ``jobs`` workers (`worker_init`); interrupted, it kills its workers at once rather than
    let them finish work nobody will store."""
    pool = SandboxPool(jobs, limits.for_unit, worker_init)
    try:
        yield pool
    except BaseException:
        pool.shutdown(kill=True)
        raise
    pool.shutdown()


@contextmanager
def make_executor(spec: str, jobs: int, limits: TimeLimits | None = None) -> Iterator[Any]:
    """'local' (a sandboxed pool of ``jobs`` workers), 'inline' (this process) or 'dask://HOST:PORT' (a
    distributed.Client; its scheduler reschedules the work of a dead worker, and there is no time limit). Every
    worker, this process for 'inline', starts with `worker_init`."""
    if spec.startswith("dask://"):
        from distributed import Client

        client = Client(f"tcp://{spec.removeprefix('dask://')}")
        try:
            client.register_worker_callbacks(worker_init)  # also runs on workers that join later
            yield client
        finally:
            client.close()
    elif spec == "local":
        with sandbox_pool(jobs, limits or TimeLimits()) as pool:
            yield pool
    elif spec == "inline":
        worker_init()
        yield InlineExecutor()
    else:
        raise ValueError(f"unknown executor {spec!r}; use 'local', 'inline' or 'dask://HOST:PORT'")


def wait_any(futures: set, timeout: float | None = None) -> tuple[set, set]:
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


@contextmanager
def signals_stop_the_run() -> Iterator[None]:
    """Ctrl-C and a kill (SIGTERM) stop the run; finished cells are already committed.

    The handler records the request before it raises KeyboardInterrupt: CasADi's integrator and Ipopt catch the
    interrupt inside a solve and report a failed solve instead, so the runner checks the record after every cell
    and drops that cell (an interrupted cell is never stored as failed) rather than going on. Pool workers ignore
    SIGINT (`benchmark.sandbox`); the parent stops them.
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


def stop_if_requested() -> None:
    if STOP_REQUESTED.is_set():
        raise KeyboardInterrupt


def worker_init() -> None:
    """What every worker does first: limit NumPy's BLAS to one thread, for play cells and trainings alike.

    Units run in parallel processes, and a multithreaded BLAS in each fights over the cores while the plant's and
    the LMPC's small matrix products gain nothing from a second thread (an LMPC decision and an RL-LMPC step are
    slower with it on loaded cores: docs/findings.md). threadpoolctl limits the libraries loaded when it is called,
    so SciPy's own BLAS (scipy.linalg's, which the plant's and the LMPC's matrix exponentials use) is loaded first:
    the worker's imports do not load it, and loaded later it would run two threads and round otherwise. The sandbox
    leaves Ctrl-C to the parent.
    """
    import scipy.linalg  # noqa: F401

    threadpool_limits(limits=1, user_api="blas")


def in_flight_limit(executor: Any) -> int:
    """How many cells to hand out at once: enough to keep every worker busy, few enough to stay resumable."""
    if isinstance(executor, InlineExecutor):
        return 1  # it runs a cell at submit time: one at a time, so each is written before the next starts
    if isinstance(executor, SandboxPool):
        workers = executor.workers
    else:
        workers = sum(executor.nthreads().values()) if hasattr(executor, "nthreads") else None
    return 2 * max(1, workers or 1)


def drain(items: Sequence[Any], fn: Callable, on_result: Callable[[Any], None], executor: Any,
          failed: Callable[[Any, str], Any], on_wait: Callable[[], None] | None = None,
          poll_s: float | None = None) -> None:
    """Hand ``items`` to the executor (a bounded number in flight, so an interrupted run loses little) and give
    each result to ``on_result`` the moment it arrives; a unit that raised, exited, crashed or ran out of time
    gives ``failed(item, reason)`` instead, and the rest go on. ``on_wait`` runs every ``poll_s`` while waiting."""
    if not items:
        return
    queue = iter(items)
    limit = in_flight_limit(executor)
    pending: dict[Any, Any] = {}
    try:
        while True:
            for item in queue:
                pending[executor.submit(fn, item)] = item
                if len(pending) >= limit:
                    break
            if not pending:
                break
            done, _ = wait_any(set(pending), poll_s)
            for fut in done:
                item = pending.pop(fut)
                try:
                    result = fut.result()
                except KeyboardInterrupt:
                    raise
                except (Exception, SystemExit) as err:
                    result = failed(item, failure_reason(err))
                stop_if_requested()  # a unit whose solve swallowed Ctrl-C is not a failed one
                on_result(result)
            if on_wait is not None:
                on_wait()
    finally:
        for fut in pending:
            fut.cancel()
