"""The local executor: worker processes that each run one unit of work (a cell, a training) at a time, so that
whatever a controller does fails that unit alone.

A unit that raises, even `SystemExit` from ``sys.exit()``, comes back as an `UnitFailed` error; a worker that dies
under its unit (``os._exit``, a segfault in native code, the OOM killer) or that runs past the unit's time limit
fails that unit with the reason, and a fresh worker takes its place. Workers watch the parent and exit when it is
gone (even after ``kill -9``), so a dead run leaves no idle processes behind.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

POLL_S = 0.1  # how often the supervisor looks at new work and the clocks of running units
STOP_GRACE_S = 2.0  # an idle worker told to stop has this long before it is killed
MAX_START_FAILURES = 3


class UnitFailed(Exception):
    """A unit of work failed in its sandbox; the message says why (its error, its exit code, its time limit)."""


def failure_reason(err: BaseException) -> str:
    """What a unit's exception says in its failed record."""
    if isinstance(err, UnitFailed):
        return str(err)
    if isinstance(err, SystemExit):  # sys.exit() inside a controller: a failure of the unit, not the run's end
        return f"sys.exit({err.code!r}) was called while it ran"
    return f"{type(err).__name__}: {err}"


def _watch_parent() -> None:
    """Exit the moment the parent process is gone (its sentinel becomes readable when it dies)."""
    parent = multiprocessing.parent_process()
    if parent is not None:
        wait([parent.sentinel])
        os._exit(1)


def _worker_main(conn: Connection, init: Callable[[], None] | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the process group; the parent decides
    threading.Thread(target=_watch_parent, daemon=True).start()
    if init is not None:
        init()
    conn.send(("ready", None))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        fn, item = message
        try:
            reply = ("result", fn(item))
        except KeyboardInterrupt:
            reply = ("interrupt", None)
        except BaseException as err:
            reply = ("error", failure_reason(err))
        try:
            conn.send(reply)
        except Exception as err:  # a result that cannot be pickled
            conn.send(("error", f"its result could not be sent back: {type(err).__name__}: {err}"))


def _exit_reason(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"its worker process was killed by {name} (a crash in native code, or killed from outside)"
    return f"its worker process exited with code {exitcode} (os._exit or a fatal error) instead of returning"


@dataclass
class _Task:
    fn: Callable[[Any], Any]
    item: Any
    future: Future
    limit_s: float | None


class _Worker:
    def __init__(self, context: Any, init: Callable[[], None] | None) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child, init), daemon=True)
        self.process.start()
        child.close()
        self.ready = False
        self.task: _Task | None = None
        self.started = 0.0

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()


class SandboxPool:
    """``jobs`` spawned worker processes behind the `concurrent.futures` interface (``submit`` returns a Future).

    ``time_limit(item)`` gives a unit's limit in seconds (None: none); ``init`` runs once in every worker.
    """

    def __init__(self, jobs: int, time_limit: Callable[[Any], float | None] = lambda item: None,
                 init: Callable[[], None] | None = None) -> None:
        # spawn: torch and CasADi start threads, which fork would copy in a broken state.
        self._context = multiprocessing.get_context("spawn")
        self._jobs = max(1, jobs)
        self._time_limit = time_limit
        self._init = init
        self._queue: queue.SimpleQueue[_Task] = queue.SimpleQueue()
        self._waiting: list[_Task] = []
        self._workers: list[_Worker] = []
        self._start_failures = 0
        self._closing = threading.Event()
        self._supervisor = threading.Thread(target=self._supervise, daemon=True)
        self._supervisor.start()

    @property
    def workers(self) -> int:
        return self._jobs

    def submit(self, fn: Callable[[Any], Any], item: Any) -> Future:
        if self._closing.is_set():
            raise RuntimeError("the pool is shut down")
        future: Future = Future()
        self._queue.put(_Task(fn, item, future, self._time_limit(item)))
        return future

    def shutdown(self, kill: bool = False) -> None:
        """Stop the workers: idle ones are asked to exit (``kill``: all killed at once); units still waiting are
        cancelled."""
        self._closing.set()
        self._supervisor.join()
        for task in self._waiting:
            task.future.cancel()
        for worker in self._workers:
            if not kill and worker.task is None and worker.process.is_alive():
                with contextlib.suppress(OSError):  # it died meanwhile
                    worker.conn.send(None)
                worker.process.join(STOP_GRACE_S)
            worker.kill()
        self._workers.clear()

    # --- the supervisor thread ---
    def _supervise(self) -> None:
        try:
            self._loop()
        except BaseException as err:  # never leave a caller waiting on futures nobody will finish
            self._closing.set()
            for task in [*self._waiting, *(w.task for w in self._workers if w.task is not None)]:
                if not task.future.done():
                    task.future.set_exception(UnitFailed(f"the pool's supervisor failed: {type(err).__name__}: "
                                                         f"{err}"))
            raise

    def _loop(self) -> None:
        while not self._closing.is_set():
            self._take_new_work()
            self._keep_workers()
            self._dispatch()
            connections = [w.conn for w in self._workers] + [w.process.sentinel for w in self._workers]
            if not connections:
                time.sleep(POLL_S)
                continue
            ready = wait(connections, timeout=POLL_S)
            for worker in list(self._workers):
                if worker.conn in ready or worker.process.sentinel in ready:
                    self._read(worker)
            self._enforce_limits()

    def _take_new_work(self) -> None:
        while True:
            try:
                task = self._queue.get_nowait()
            except queue.Empty:
                return
            if task.future.set_running_or_notify_cancel():
                self._waiting.append(task)

    def _keep_workers(self) -> None:
        """As many workers as there is work for, up to ``jobs``: a dead worker is replaced when work waits."""
        busy = sum(1 for w in self._workers if w.task is not None)
        while len(self._workers) < min(self._jobs, busy + len(self._waiting)):
            self._workers.append(_Worker(self._context, self._init))

    def _dispatch(self) -> None:
        for worker in self._workers:
            if worker.ready and worker.task is None and self._waiting:
                task = self._waiting.pop(0)
                try:
                    worker.conn.send((task.fn, task.item))
                except OSError:  # it died just now; the unit waits for the next worker
                    self._waiting.insert(0, task)
                    continue
                worker.task, worker.started = task, time.monotonic()

    def _read(self, worker: _Worker) -> None:
        try:
            while worker.conn.poll():
                kind, payload = worker.conn.recv()
                if kind == "ready":
                    worker.ready, self._start_failures = True, 0
                    continue
                task, worker.task = worker.task, None
                if task is None:
                    continue
                if kind == "result":
                    task.future.set_result(payload)
                elif kind == "interrupt":
                    task.future.set_exception(KeyboardInterrupt())
                else:
                    task.future.set_exception(UnitFailed(payload))
        except (EOFError, OSError):
            pass
        if not worker.process.is_alive():
            self._retire(worker, _exit_reason(worker.process.exitcode))

    def _enforce_limits(self) -> None:
        now = time.monotonic()
        for worker in list(self._workers):
            task = worker.task
            if task is not None and task.limit_s is not None and now - worker.started > task.limit_s:
                self._retire(worker, f"it ran longer than its time limit of {task.limit_s:g} s and was stopped "
                                     "(--cell-timeout)")

    def _retire(self, worker: _Worker, reason: str) -> None:
        worker.kill()
        self._workers.remove(worker)
        if worker.task is not None:
            worker.task.future.set_exception(UnitFailed(reason))
            worker.task = None
        elif not worker.ready:
            # A worker that dies before it can take work would die again: after a few, the waiting units fail.
            self._start_failures += 1
            if self._start_failures >= MAX_START_FAILURES:
                for task in self._waiting:
                    task.future.set_exception(UnitFailed(f"worker processes cannot start: {reason}"))
                self._waiting.clear()
