"""Cache identity: a cell is what actually ran (the registered target and its source), a price day is its content
and its name is unique in a run."""

from __future__ import annotations

import sys
from datetime import datetime, timedelta

import pytest

from benchmark.controller import BUILT_IN_CONTROLLERS, controller_target, register_controller
from benchmark.experiment import ControllerSpec, Experiment, parse_experiment
from benchmark.plant import PlantParameters
from benchmark.runner import Cell, run_experiment, scenarios_for
from benchmark.scenarios import get_set
from benchmark.store import Store
from benchmark.tables import kpi_table

FAKE = '''
from baselines.steady_state import SteadyStateController


class Fake(SteadyStateController):
    name = "fake"
'''


def test_a_registered_name_cannot_take_over_a_built_in_controller():
    assert "steady_state" in BUILT_IN_CONTROLLERS
    with pytest.raises(ValueError, match="'steady_state' is a built-in controller"):
        register_controller("steady_state", "fixture_controllers:OverProducer")
    with pytest.raises(ValueError, match="built-in controller"):
        parse_experiment({"register": {"lmpc": "fixture_controllers:OverProducer"},
                          "controllers": {"lmpc": {}}}, "x.toml")
    assert controller_target("steady_state") == "baselines.steady_state:SteadyStateController"
    register_controller("steady_state", "baselines.steady_state:SteadyStateController")  # the same target is fine


def test_editing_a_registered_controller_makes_new_cells(tmp_path, monkeypatch):
    module = tmp_path / "user_controller_mod.py"
    module.write_text(FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    register_controller("user_fake", "user_controller_mod:Fake")
    day = get_set("epex3")[0]

    def cell(target: str) -> Cell:
        return Cell("user_fake", {}, day, 0, PlantParameters(), str(tmp_path / "s.db"), None, target=target)

    first = cell("user_controller_mod:Fake").cell_hash
    assert cell("user_controller_mod:Fake").cell_hash == first
    module.write_text(FAKE + "\n# a changed line\n")
    assert cell("user_controller_mod:Fake").cell_hash != first
    # Another target under the same name is another cell too.
    assert cell("baselines.steady_state:SteadyStateController").cell_hash != first
    sys.modules.pop("user_controller_mod", None)


def _csv(path, start: datetime, prices: list[float]) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["timestamp,price"] + [f"{(start + timedelta(hours=h)).isoformat()},{p}" for h, p in enumerate(prices)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_two_files_with_one_name_keep_their_days_apart(tmp_path):
    start = datetime(2024, 3, 4)
    a = _csv(tmp_path / "a" / "prices.csv", start, [50.0 + h for h in range(48)])
    b = _csv(tmp_path / "b" / "prices.csv", start, [150.0 - h for h in range(48)])
    experiment = Experiment("t", (ControllerSpec("steady_state"),), scenarios=(a, b), bound=None)
    names = sorted(s.name for s in scenarios_for(experiment, 0))
    assert names == ["a/prices/2024-03-04", "a/prices/2024-03-05", "b/prices/2024-03-04", "b/prices/2024-03-05"]
    store = Store(tmp_path / "s.db")
    summary = run_experiment(experiment, store, "t", jobs=1, progress=False)
    assert summary.finished == 4
    table = kpi_table(store, "t")
    assert table["scenario"].nunique() == 4 and (table["savings_pct"] == 0.0).all()
