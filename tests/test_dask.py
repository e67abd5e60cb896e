"""Scale-out for real: a dask scheduler and two workers on 127.0.0.1 (the `distributed` package's own CLIs) run an
experiment with training and play cells; one worker is killed mid-training; the run still completes, with every
cell once and the KPIs of a local run."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from stored import short_rl_experiment

from benchmark.store import Store
from benchmark.tables import kpi_table

ROOT = Path(__file__).resolve().parent.parent
DASK = Path(sys.executable).parent / "dask"
TIMING = {"solve_p50_s", "solve_p95_s", "solve_max_s", "wall_time_s", "created_at", "cell_hash"}
EXPERIMENT = short_rl_experiment("dask", 400, 100, ("steady_state", "lmpc", "direct_rl"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(*args: str, log: Path) -> subprocess.Popen:
    # Own session: killing a worker kills its nanny and its process, nothing else.
    return subprocess.Popen([str(DASK), *args], cwd=ROOT, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _kill(process: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)


def _kpis(store: Path) -> pd.DataFrame:
    table = kpi_table(Store(store, read_only=True), "dask")
    keep = [c for c in table.columns if c not in TIMING]
    return table[keep].sort_values(["controller", "seed", "scenario"]).reset_index(drop=True)


@pytest.mark.skipif(not DASK.exists(), reason="the dask CLI is not installed")
def test_a_dask_cluster_with_a_killed_worker_gives_every_cell_once_and_the_local_kpis(tmp_path):
    (tmp_path / "dask.toml").write_text(EXPERIMENT)
    port = _free_port()
    scheduler = _start("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                       log=tmp_path / "scheduler.log")
    address = f"127.0.0.1:{port}"
    workers = [_start("worker", f"tcp://{address}", "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                      "--memory-limit", "0", log=tmp_path / f"worker{i}.log") for i in range(2)]
    store = tmp_path / "cluster" / "s.db"
    try:
        run = subprocess.Popen([sys.executable, "-m", "benchmark", "run", "--experiment", str(tmp_path / "dask.toml"),
                                "--executor", f"dask://{address}", "--store", str(store)], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # Both trainings running (each worker has one thread, so one each): kill the first worker.
        progress = store.parent / "cache" / "progress"
        deadline = time.monotonic() + 240
        while len([p for p in progress.glob("*") if p.suffix != ".partial"]) < 2:
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "the trainings never started on the cluster"
            time.sleep(0.2)
        _kill(workers[0])
        _out, err = run.communicate(timeout=600)
        assert run.returncode == 0, err
    finally:
        for process in (*workers, scheduler):
            _kill(process)
    cells = Store(store, read_only=True).cells("dask")
    assert len(cells) == cells["cell_hash"].nunique() == 4 and (cells["status"] == "ok").all()
    assert sorted(Store(store, read_only=True).policies("dask")["seed"]) == [0, 1]
    local = tmp_path / "local" / "s.db"
    subprocess.run([sys.executable, "-m", "benchmark", "run", "--experiment", str(tmp_path / "dask.toml"),
                    "--jobs", "1", "--store", str(local)], cwd=ROOT, check=True, capture_output=True)
    pd.testing.assert_frame_equal(_kpis(store), _kpis(local))
