"""Executors of a run (in-process, a local process pool, a Dask cluster) and the loop that feeds them.

`drain` hands units of work (cells, trainings) to any of them with a bounded number in flight, so an interrupted
run loses little, and gives each result to the caller the moment it arrives. Ctrl-C and SIGTERM stop a run
(`signals_stop_the_run`); pool workers leave the interrupt to the parent, which stops them.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any

from benchmark.cells import single_threaded_blas
from benchmark.episode import STOP_REQUESTED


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
    """A pool of ``jobs`` spawned workers (`worker_init`); interrupted, it stops its workers at once rather than
    let them finish work nobody will store."""
    import multiprocessing

    # spawn: torch and CasADi start threads, which fork would copy in a broken state.
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=worker_init)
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
    SIGINT (`worker_init`); the parent stops them.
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
    """Every pool worker: one BLAS thread (see `single_threaded_blas`) and no SIGINT of its own (Ctrl-C reaches
    the whole process group; the parent decides and stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_threaded_blas()


def in_flight_limit(executor: Any) -> int:
    """How many cells to hand out at once: enough to keep every worker busy, few enough to stay resumable."""
    if isinstance(executor, InlineExecutor):
        return 1  # it runs a cell at submit time: one at a time, so each is written before the next starts
    workers = getattr(executor, "_max_workers", None)
    if workers is None and hasattr(executor, "nthreads"):
        workers = sum(executor.nthreads().values())
    return 2 * max(1, workers or 1)


def drain(items: Sequence[Any], fn: Callable, on_result: Callable[[Any], None], executor: Any,
           on_wait: Callable[[], None] | None = None, poll_s: float | None = None) -> None:
    """Hand ``items`` to the executor (a bounded number in flight, so an interrupted run loses little) and give
    each result to ``on_result`` the moment it arrives; ``on_wait`` runs every ``poll_s`` while waiting."""
    if not items:
        return
    queue = iter(items)
    limit = in_flight_limit(executor)
    pending: set = set()
    try:
        while True:
            for item in queue:
                pending.add(executor.submit(fn, item))
                if len(pending) >= limit:
                    break
            if not pending:
                break
            done, pending = wait_any(pending, poll_s)
            for fut in done:
                result = fut.result()
                stop_if_requested()  # a unit whose solve swallowed Ctrl-C is not a failed one
                on_result(result)
            if on_wait is not None:
                on_wait()
    finally:
        for fut in pending:
            fut.cancel()

