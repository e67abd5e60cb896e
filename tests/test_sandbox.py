"""Every unit of work runs in a sandbox: whatever a controller does (raise, sys.exit, os._exit, a native crash, never
return) fails its unit alone, the worker is replaced, the run goes on, and no worker outlives the run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from sandbox_units import behave, blas_threads

from benchmark.sandbox import SandboxPool, UnitFailed

ROOT = Path(__file__).resolve().parent.parent
HOW = ("ok", "raise", "exit", "os_exit", "crash", "hang", "ok again")


def _children(pid: int, marker: str = "") -> set[int]:
    """Live processes whose parent is ``pid`` (and whose command line holds ``marker``)."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                command = (entry / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z" and marker in command:
                found.add(int(entry.name))
    return found


def _gone(pids: set[int], within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if not any(Path(f"/proc/{p}").exists() and "Z" not in _state(p) for p in pids):
            return True
        time.sleep(0.05)
    return False


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"


def test_every_pool_worker_plays_with_one_blas_thread():
    from benchmark.executors import make_executor

    with make_executor("local", 1) as pool:
        assert pool.submit(blas_threads, None).result(timeout=60) == {1}


@pytest.mark.parametrize("jobs", [1, 2])
def test_each_misbehaving_unit_fails_alone_with_its_reason_and_its_worker_is_replaced(jobs):
    pool = SandboxPool(jobs, time_limit=lambda how: 1.5 if how == "hang" else None)
    try:
        futures = {how: pool.submit(behave, how) for how in HOW}
        outcomes = {}
        for how, future in futures.items():
            try:
                outcomes[how] = future.result(timeout=60)
            except UnitFailed as err:
                outcomes[how] = f"failed: {err}"
        workers = _children(os.getpid(), "spawn_main")
    finally:
        pool.shutdown()
    assert outcomes["ok"].startswith("ok from") and outcomes["ok again"].startswith("ok again from")
    assert outcomes["raise"] == "failed: RuntimeError: raised on purpose"
    assert outcomes["exit"] == "failed: sys.exit(0) was called while it ran"
    assert "exited with code 3" in outcomes["os_exit"]
    assert "killed by SIGSEGV" in outcomes["crash"]
    assert "time limit of 1.5 s" in outcomes["hang"]
    assert 1 <= len(workers) <= jobs  # dead workers were replaced, not piled up
    assert _gone(workers, within_s=10)


PARENT = textwrap.dedent("""
    import os, sys, time
    sys.path[:0] = [{tests!r}, {root!r}]
    from benchmark.sandbox import SandboxPool
    from sandbox_units import behave
    from test_sandbox import _children
    pool = SandboxPool(2)
    futures = [pool.submit(behave, "hang") for _ in range(2)]
    while len(_children(os.getpid(), "spawn_main")) < 2:
        time.sleep(0.05)
    time.sleep(1.0)  # both workers are inside their units
    print(" ".join(map(str, _children(os.getpid()))), flush=True)  # the workers and the resource tracker
    time.sleep(3600)
""")


def test_killing_the_parent_leaves_no_worker_behind():
    code = PARENT.format(tests=str(ROOT / "tests"), root=str(ROOT))
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        line = parent.stdout.readline()
        descendants = {int(p) for p in line.split()}
        assert len(descendants) >= 3, line
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        assert _gone(descendants, within_s=10), "workers (or the resource tracker) outlived a killed parent"
    finally:
        parent.kill()


MISBEHAVING = """
name = "misbehave"
scenarios = ["epex_da/2023-07-15"]
[bound]
controller = "none"
[register]
crasher = "fixture_controllers:Misbehaver"
exiter = "fixture_controllers:Misbehaver"
sleeper = "fixture_controllers:Misbehaver"
[controllers.steady_state]
[controllers.crasher]
how = "crash"
[controllers.exiter]
how = "exit"
[controllers.sleeper]
how = "hang"
"""


@pytest.mark.slow  # an interpreter and its workers start, a worker is replaced twice (≈20 s)
@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_run_with_a_crash_an_exit_and_a_stuck_cell_stores_each_and_goes_on(jobs, tmp_path):
    from benchmark.store import Store

    (tmp_path / "exp.toml").write_text(MISBEHAVING)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    store = tmp_path / "s.db"
    run = subprocess.run([sys.executable, "-m", "benchmark", "run", "--experiment", str(tmp_path / "exp.toml"),
                          "--jobs", jobs, "--cell-timeout", "5", "--store", str(store)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr
    assert run.stdout.strip().splitlines()[-1] == "run: misbehave"
    assert "1 of 4 cells ok, 3 failed" in run.stderr
    cells = Store(store, read_only=True).cells("misbehave").set_index("controller")
    assert cells.loc["steady_state", "status"] == "ok"
    assert "killed by SIGSEGV" in cells.loc["crasher", "error"]
    assert cells.loc["exiter", "error"] == "sys.exit(0) was called while it ran"
    assert "time limit of 5 s" in cells.loc["sleeper", "error"]
    assert not _children(os.getpid(), "spawn_main")
