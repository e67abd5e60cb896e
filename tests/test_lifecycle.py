"""One life cycle in the runner: trainings are cells, play cells receive their policy, one progress display."""

from __future__ import annotations

import io
import json
import re
from dataclasses import replace
from pathlib import Path

import fixture_controllers
import pandas as pd
import pytest
from stored import short_rl_experiment

from benchmark import cli
from benchmark.experiment import ControllerSpec, Experiment, TrainingSpec, TrainingTable
from benchmark.plan import plan_run
from benchmark.progress import RunProgress
from benchmark.runner import run_experiment
from benchmark.store import Store
from benchmark.tables import kpi_table

ROOT = Path(__file__).resolve().parent.parent
DAYS = ("epex_da/2024-03-10", "epex_da/2024-06-02")


INLINE = {"executor_spec": "inline", "progress": False}  # in this process: monkeypatched fixtures reach it


@pytest.fixture
def toy(registered):
    registered("toy_rl", fixture_controllers.TOY_ENTRY)
    return "toy_rl"


def _experiment(*controllers: str, seeds=(0, 1), steps: int = 300) -> Experiment:
    return Experiment("life", tuple(ControllerSpec(c) for c in controllers), scenarios=DAYS, seeds=seeds,
                      training=TrainingTable(TrainingSpec(steps=steps, bound=False)), bound=None)


def test_a_trained_toy_controller_is_one_registry_entry_through_run_show_export_and_report(toy, tmp_path, capsys):
    (tmp_path / "life.toml").write_text(
        'name = "life"\nscenarios = ["epex_da/2024-03-10"]\nseeds = [0, 1]\n[bound]\ncontroller = "none"\n'
        '[training]\nsteps = 200\nbound = false\n[controllers.steady_state]\n[controllers.toy_rl]\n')
    store = str(tmp_path / "s.db")
    assert cli.main(["run", "--experiment", str(tmp_path / "life.toml"), "--store", store, "--jobs", "1"]) == 0
    table = kpi_table(Store(store), "life")
    toy_rows = table[table["controller"] == "toy_rl"]
    assert sorted(toy_rows["seed"]) == [0, 1] and (toy_rows["status"] == "ok").all()
    # each seed played its own policy: air flow 43 + 0.5 seed
    energy = toy_rows.set_index("seed")["energy_mwh"]
    assert energy[1] > energy[0]
    curves = Store(store).learning_curves("life")
    assert sorted(curves.groupby("seed").size()) == [3, 3]
    capsys.readouterr()
    assert cli.main(["show", "life", "--store", store]) == 0
    assert "toy_rl" in capsys.readouterr().out
    assert cli.main(["export", "life", "--csv", str(tmp_path / "out"), "--store", store]) == 0
    exported = pd.read_csv(tmp_path / "out" / "learning_curves.csv")
    assert set(exported["controller"]) == {"toy_rl"}
    assert cli.main(["report", "life", "--store", store, "--out", str(tmp_path / "report")]) == 0
    assert "toy_rl" in (tmp_path / "report" / "report.html").read_text()


def test_a_second_run_trains_and_plays_nothing_and_keeps_every_timestamp(toy, tmp_path):
    store = Store(tmp_path / "s.db")
    first = run_experiment(_experiment("steady_state", toy), store, "life", **INLINE)
    assert (first.trainings, first.trained, first.failed) == (2, 2, 0) and first.finished == first.total == 6
    stamps = (store.cells("life")[["cell_hash", "created_at"]], store.policies("life")[["training_hash", "created_at"]])
    again = run_experiment(_experiment("steady_state", toy), store, "life", **INLINE)
    assert (again.trained, again.computed, again.finished) == (0, 0, 6)
    assert stamps[0].equals(store.cells("life")[["cell_hash", "created_at"]])
    assert stamps[1].equals(store.policies("life")[["training_hash", "created_at"]])
    # Another run with the same trainings finds them too: a policy is never trained twice.
    other = run_experiment(_experiment(toy), store, "other", **INLINE)
    assert other.trained == 0 and set(store.policies("other")["training_hash"]) == set(stamps[1]["training_hash"])


def test_trainings_get_their_validation_references_from_cells_of_the_experiments_reference_and_bound(toy, tmp_path):
    store = Store(tmp_path / "s.db")
    experiment = replace(_experiment(toy, seeds=(0,)), training=TrainingTable(TrainingSpec(steps=100)),
                         bound=ControllerSpec("lmpc"))  # any controller can be the bound; the LMPC is quick
    run_experiment(experiment, store, "life", **INLINE)
    (reference,) = json.loads(store.policies("life")["meta"].iloc[0])["references"]
    cells = store.cells(hashes=store.ok_cell_hashes(store.cells()["cell_hash"])).set_index("controller")
    validation = cells[cells["scenario"] == "epex_da/2023-03-02"]
    assert reference["reference_cost"] == validation.loc["steady_state", "adjusted_cost"]
    assert reference["bound_cost"] == validation.loc["lmpc", "adjusted_cost"]


def test_a_run_trained_anew_under_the_same_id_counts_each_day_once(toy, tmp_path):
    store = Store(tmp_path / "s.db")
    run_experiment(_experiment("steady_state", toy, steps=300), store, "life", **INLINE)
    again = run_experiment(_experiment("steady_state", toy, steps=600), store, "life", **INLINE)
    assert again.trained == 2
    table = kpi_table(store, "life")
    assert len(table) == 6 and not table.duplicated(["controller", "scenario", "seed"]).any()
    new = set(store.policies("life")["training_hash"])
    played = {json.loads(c)["policy"] for c in store.cells("life").query("controller == 'toy_rl'")["config"]}
    assert played == new  # the run's toy cells are the new policies' cells only


def test_budget_and_options_are_part_of_a_trainings_identity(toy, tmp_path):
    store = Store(tmp_path / "s.db")
    short, long = (plan_run(_experiment(toy, steps=s), store, "x").trainings[("toy_rl", 0)] for s in (300, 600))
    assert short.training_hash != long.training_hash
    play = {s: plan_run(_experiment(toy, steps=s), store, "x").play[0] for s in (300, 600)}
    assert play[300].policy_hash == short.training_hash and play[300].cell_hash != play[600].cell_hash


def test_a_training_stopped_by_ctrl_c_is_not_stored_and_is_trained_next_time(toy, tmp_path, monkeypatch):
    store = Store(tmp_path / "s.db")
    monkeypatch.setattr(fixture_controllers, "STOP_NEXT_TRAINING", True)
    stopped = run_experiment(_experiment(toy, seeds=(0,)), store, "life", **INLINE)
    assert stopped.interrupted and store.policies("life").empty and store.cells("life").empty
    monkeypatch.setattr(fixture_controllers, "STOP_NEXT_TRAINING", False)
    resumed = run_experiment(_experiment(toy, seeds=(0,)), store, "life", **INLINE)
    assert (resumed.trained, resumed.finished, resumed.failed) == (1, 2, 0)


def test_a_failed_training_fails_its_play_cells_only_and_is_trained_again(toy, tmp_path, monkeypatch):
    store = Store(tmp_path / "s.db")
    monkeypatch.setattr(fixture_controllers, "FAIL_NEXT_TRAINING", True)
    summary = run_experiment(_experiment("steady_state", toy, seeds=(0,)), store, "life", **INLINE)
    assert (summary.training_failed, summary.failed, summary.finished) == (1, 2, 2)
    errors = store.cells("life").set_index("controller")["error"]
    assert errors["toy_rl"].str.contains("training failed: RuntimeError: the toy trainer failed on purpose").all()
    monkeypatch.setattr(fixture_controllers, "FAIL_NEXT_TRAINING", False)
    again = run_experiment(_experiment("steady_state", toy, seeds=(0,)), store, "life", **INLINE)
    assert (again.trained, again.failed, again.finished) == (1, 0, 4)


def test_no_train_leaves_play_cells_of_untrained_policies_waiting(toy, tmp_path):
    store = Store(tmp_path / "s.db")
    summary = run_experiment(_experiment("steady_state", toy), store, "life", **INLINE, train=False)
    assert (summary.trained, summary.waiting, summary.finished, summary.total) == (0, 4, 2, 6)


def test_dry_run_prints_the_plan_with_cached_work_and_an_estimate_from_stored_timings(toy, tmp_path, capsys):
    (tmp_path / "life.toml").write_text(
        'name = "life"\nscenarios = ["epex_da/2024-03-10"]\nseeds = [0, 1]\n[bound]\ncontroller = "none"\n'
        '[training]\nsteps = 200\nbound = false\n[controllers.lmpc]\n[controllers.toy_rl]\n')
    args = ["run", "--experiment", str(tmp_path / "life.toml"), "--store", str(tmp_path / "s.db"), "--jobs", "1"]
    assert cli.main([*args, "--dry-run"]) == 0
    before = capsys.readouterr().out
    assert not (tmp_path / "s.db").exists()  # a dry run computes and stores nothing
    assert re.search(r"training\s+toy_rl \(toy, 200 steps\)\s+2\s+0\s+2", before)
    assert re.search(r"play\s+lmpc\s+1\s+0\s+1", before) and "estimate: none" in before
    assert cli.main(args) == 0
    capsys.readouterr()
    assert cli.main([*args, "--dry-run"]) == 0
    after = capsys.readouterr().out
    # An estimate from the stored timings (its value is the toys' wall time: more on a loaded machine).
    assert re.search(r"play\s+toy_rl\s+2\s+2\s+0", after) and re.search(r"estimate: ≈\d+\.\d min", after)


def test_train_command_trains_without_playing(toy, tmp_path):
    store = tmp_path / "s.db"
    (tmp_path / "t.toml").write_text('[training]\nbound = false\n[controllers.toy_rl]\n')
    assert cli.main(["train", "--agent", "toy_rl", "--seeds", "2", "--steps", "100", "--run-id", "t",
                     "--experiment", str(tmp_path / "t.toml"), "--store", str(store), "--jobs", "1"]) == 0
    policies = Store(store).policies("t")
    assert sorted(policies["seed"]) == [0, 1] and Store(store).cells("t").empty


def test_progress_in_a_log_is_a_line_at_most_every_interval_and_the_last():
    stream = io.StringIO()
    quiet = RunProgress(None, every_s=3600.0, stream=stream)
    assert quiet.mode == "log"  # not a terminal
    with quiet.phase("play", 3) as phase:
        for cell in ("a", "b", "c"):
            phase.advance(1, cell)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1 and re.match(r"\[\d+\.\d min\] play: 3/3 cells, .* \(last: c\)$", lines[0])
    stream = io.StringIO()
    chatty = RunProgress(None, every_s=0.0, stream=stream)
    with chatty.phase("training", 1000, unit="step") as phase:
        phase.set_done(400)
        phase.set_done(1000, "done")
    lines = stream.getvalue().splitlines()
    assert "training: 400/1000 steps" in lines[0] and "left" in lines[0] and "1000/1000 steps" in lines[1]
    assert RunProgress(False, stream=(silent := io.StringIO())).mode == "off" and not silent.getvalue()
    # Waiting on a long cell: the runner's poll repeats the count, so the log still moves.
    stream = io.StringIO()
    with RunProgress(None, every_s=0.0, stream=stream).phase("bound", 16) as phase:
        phase.advance(1, "enmpc day 1 ok")
        phase.set_done(phase.done)
    assert [line.split("] ")[1] for line in stream.getvalue().splitlines()] == [
        "bound: 1/16 cells, 0.0 min in this phase, ≈0.0 min left (last: enmpc day 1 ok)"] * 2


def test_nothing_below_the_runner_opens_the_store():
    for package in ("agents", "baselines"):
        for path in (ROOT / package).rglob("*.py"):
            assert "Store(" not in path.read_text() and "benchmark.store" not in path.read_text(), path


def test_an_experiment_file_registers_a_whole_entry_trained_controllers_included(tmp_path):
    from benchmark.controller import is_trained, unregister_controller
    from benchmark.experiment import load_experiment

    (tmp_path / "mine.toml").write_text(
        'scenarios = ["epex_da/2024-03-10"]\n[bound]\ncontroller = "none"\n[training]\nsteps = 100\nbound = false\n'
        '[register.my_rl]\ntarget = "fixture_controllers:ToyPolicy"\nseeded = true\n'
        'trainer = "fixture_controllers:TOY_TRAINER"\noptions = "fixture_controllers:ToyOptions"\n'
        '[controllers.my_rl]\n')
    try:
        experiment = load_experiment(tmp_path / "mine.toml")
        assert is_trained("my_rl")
        summary = run_experiment(experiment, Store(tmp_path / "s.db"), "mine", **INLINE)
        assert (summary.trained, summary.finished, summary.failed) == (1, 1, 0)
        bad = (tmp_path / "mine.toml").read_text().replace("[controllers.my_rl]", "[controllers.my_rl]\nspeed = 1")
        (tmp_path / "bad.toml").write_text(bad)
        with pytest.raises(ValueError, match=r"unknown toy_rl option\(s\) \['speed'\]"):
            run_experiment(load_experiment(tmp_path / "bad.toml"), Store(tmp_path / "s.db"), "bad", **INLINE)
    finally:
        unregister_controller("my_rl")
    with pytest.raises(ValueError, match=r"\[register.x\] needs target = .* or like"):
        from benchmark.experiment import parse_experiment

        parse_experiment({"register": {"x": {"seeded": True}}, "controllers": {"steady_state": {}}}, "y.toml")


INTERRUPTED = short_rl_experiment("cut", 1500, 500, ("steady_state", "direct_rl"))


def _trainings_in(db: Path) -> dict[str, float]:
    import sqlite3

    try:
        with sqlite3.connect(db, timeout=5) as con:
            return dict(con.execute("SELECT training_hash, created_at FROM trainings WHERE status = 'ok'"))
    except sqlite3.OperationalError:
        return {}


@pytest.mark.slow  # two real trainings, interrupted twice
@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGKILL"])
def test_a_run_interrupted_during_training_resumes_and_trains_only_what_was_not_finished(tmp_path, signal_name):
    import signal
    import subprocess
    import sys
    import time

    (tmp_path / "cut.toml").write_text(INTERRUPTED)
    db = tmp_path / "s.db"
    cmd = [sys.executable, "-m", "benchmark", "run", "--experiment", str(tmp_path / "cut.toml"), "--store", str(db),
           "--jobs", "1"]
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not _trainings_in(db):  # one policy trained, the other one in training (jobs 1: one at a time)
        assert run.poll() is None and time.monotonic() < deadline, run.communicate()
        time.sleep(0.2)
    time.sleep(1.0)
    run.send_signal(getattr(signal, signal_name))
    run.communicate(timeout=60)
    assert run.returncode == (130 if signal_name == "SIGINT" else -signal.SIGKILL)
    first = _trainings_in(db)
    assert len(first) == 1  # the interrupted training stored nothing
    cells_before = Store(db, read_only=True).cells()[["cell_hash", "created_at"]]
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "trained 1/1" in again.stderr  # only the unfinished training ran
    after = _trainings_in(db)
    assert len(after) == 2 and all(after[h] == t for h, t in first.items())
    cells_after = Store(db, read_only=True).cells().set_index("cell_hash")["created_at"]
    assert all(cells_after[h] == t for h, t in cells_before.itertuples(index=False))
    assert len(Store(db, read_only=True).cells("cut")) == 3  # steady state + two seeds of direct_rl


def test_a_budget_sweep_registers_the_agent_like_itself_under_other_names(toy, tmp_path):
    from benchmark.controller import controller_entry, unregister_controller
    from benchmark.experiment import load_experiment

    (tmp_path / "sweep.toml").write_text(
        'scenarios = ["epex_da/2024-03-10"]\nseeds = [0]\n[bound]\ncontroller = "none"\n'
        '[training]\nsteps = 200\nbound = false\n[training.toy_600]\nsteps = 600\n'
        '[register.toy_600]\nlike = "toy_rl"\n[controllers.toy_rl]\n[controllers.toy_600]\n')
    try:
        experiment = load_experiment(tmp_path / "sweep.toml")
        assert controller_entry("toy_600") == controller_entry("toy_rl")
        summary = run_experiment(experiment, Store(tmp_path / "s.db"), "sweep", **INLINE)
        assert (summary.trained, summary.finished) == (2, 2)
        curves = Store(tmp_path / "s.db").learning_curves("sweep")
        assert curves.groupby("controller")["timesteps"].max().to_dict() == {"toy_600": 600, "toy_rl": 200}
    finally:
        unregister_controller("toy_600")


def test_an_alias_training_table_starts_from_the_table_of_the_agent_it_is_like(toy, tmp_path):
    from benchmark.controller import unregister_controller
    from benchmark.experiment import load_experiment

    (tmp_path / "sweep.toml").write_text(
        '[training]\nsteps = 200\n[training.toy_rl]\neval_every = 50\nair_flow_mol_s = 44.0\n'
        '[training.toy_600]\nsteps = 600\n[register.toy_600]\nlike = "toy_rl"\n[controllers.toy_600]\n')
    try:
        training = load_experiment(tmp_path / "sweep.toml").training
        spec, _ = training.for_agent("toy_rl")
        assert (spec.steps, spec.eval_every) == (200, 50)
        alias, options = training.for_agent("toy_600")
        assert (alias.steps, alias.eval_every, options) == (600, 50, {"air_flow_mol_s": 44.0})
    finally:
        unregister_controller("toy_600")
