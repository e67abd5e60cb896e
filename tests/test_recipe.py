"""docs/architecture.md's recipe for a new controller, followed literally with the toys of `tests/recipe_toy.py`:
registered by an experiment file with their options classes (and, for the trained one, its trainer), a bad option
or a bad [training] key stops the run before anything is computed, and a good file runs, shows and exports; a
package's entry point registers the same entry."""

from __future__ import annotations

import importlib.metadata
import re

import pandas as pd
import pytest
import recipe_toy

import benchmark.controller
from benchmark import cli
from benchmark.controller import ENTRY_POINT_GROUP, check_options, controller_entry, unregister_controller
from benchmark.store import Store

REGISTER = """
[register.hold]
target = "recipe_toy:HoldController"
options = "recipe_toy:HoldOptions"
[register.learned]
target = "recipe_toy:LearnedController"
options = "recipe_toy:LearnedOptions"
seeded = true
trainer = "recipe_toy:LEARNER"
"""
GOOD = """
name = "recipe"
scenarios = ["epex_da/2024-03-10"]
seeds = [0, 1]
[bound]
controller = "none"
[training]
steps = 200
eval_every = 100
bound = false
start_mol_s = 43.5
[controllers.hold]
air_flow_mol_s = 45.0
[controllers.learned]
offset_mol_s = 0.25
"""


@pytest.fixture
def experiment(tmp_path):
    """Writes the experiment file (the good one, with ``old`` replaced by ``new``) and returns run's arguments."""

    def write(old: str = "", new: str = "") -> list[str]:
        path = tmp_path / "recipe.toml"
        path.write_text(GOOD.replace(old, new) + REGISTER)
        return ["run", "--experiment", str(path), "--store", str(tmp_path / "s.db"), "--jobs", "1"]

    yield write
    for name in ("hold", "learned"):
        unregister_controller(name)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("air_flow_mol_s = 45.0", "air_flow = 45.0", r"controller hold: unknown hold option\(s\) \['air_flow'\]"),
        ("air_flow_mol_s = 45.0", "air_flow_mol_s = 60.0", "controller hold: hold options: air_flow_mol_s must be in"),
        ("offset_mol_s = 0.25", "offset = 0.25", r"controller learned: unknown learned option\(s\) \['offset'\]"),
        ("start_mol_s = 43.5", "start = 43.5",
         r"\[training\] of learned: unknown learner \[training\] option\(s\) \['start'\]; valid options: start_mol_s"),
        ("start_mol_s = 43.5", 'start_mol_s = "high"',
         r"\[training\] of learned: .*start_mol_s = 'high': expected float"),
    ],
)
def test_a_bad_option_or_training_key_stops_the_run_before_anything_is_computed(experiment, tmp_path, capsys, old,
                                                                                   new, message):
    assert cli.main(experiment(old, new)) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "s.db").exists()  # no cell, no training, no run: the store the run made is gone again


def test_a_good_file_runs_its_registered_controllers_and_shows_them(experiment, tmp_path, capsys):
    assert cli.main(experiment()) == 0
    store = Store(tmp_path / "s.db", read_only=True)
    policies = store.policies("recipe")
    assert sorted(policies["seed"]) == [0, 1] and set(policies["algo"]) == {"pick"}
    capsys.readouterr()
    assert cli.main(["show", "recipe", "--store", str(tmp_path / "s.db")]) == 0
    shown = capsys.readouterr().out
    assert "hold" in shown and "learned" in shown
    assert cli.main(["export", "recipe", "--csv", str(tmp_path / "out"), "--store", str(tmp_path / "s.db")]) == 0
    kpis = pd.read_csv(tmp_path / "out" / "kpis.csv")
    assert (kpis["status"] == "ok").all() and sorted(kpis["controller"]) == ["hold", "learned", "learned"]
    # Each seed's policy (43.5 + 0.5 seed mol/s of air, plus the 0.25 offset): more air, more energy.
    energy = kpis.set_index(["controller", "seed"])["energy_mwh"]
    assert energy[("learned", 0)] < energy[("learned", 1)] < energy[("hold", 0)]


def test_a_package_registers_the_same_entry_under_the_entry_point_group(monkeypatch):
    point = importlib.metadata.EntryPoint("packaged_hold", "recipe_toy:HOLD_ENTRY", ENTRY_POINT_GROUP)
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: [point] if group == ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(benchmark.controller, "_ENTRY_POINTS_LOADED", False)
    try:
        assert controller_entry("packaged_hold") == recipe_toy.HOLD_ENTRY
        assert check_options("packaged_hold", {"air_flow_mol_s": 45.0})
        with pytest.raises(ValueError, match=r"unknown hold option\(s\) \['air_flow'\]"):
            check_options("packaged_hold", {"air_flow": 45.0})
    finally:
        unregister_controller("packaged_hold")
