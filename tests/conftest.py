"""Shared fixtures, built once per session: the default plant parameters and its nominal steady state; for the RL
tests, a validation day, training days, the day's references (without the eNMPC bound) and a short direct-RL
training on them."""

from __future__ import annotations

import numpy as np
import pytest
from stored import short_training

from benchmark.plant import PlantParameters, PlantState, steady_state


@pytest.fixture(scope="session")
def params() -> PlantParameters:
    return PlantParameters()


@pytest.fixture(scope="session")
def nominal(params: PlantParameters) -> tuple[PlantState, np.ndarray]:
    """(state, inputs) of the nominal steady state.

    The arrays are shared by every test of the session, so they are read-only: copy them before modifying.
    """
    state, inputs = steady_state(params)
    for arr in (state.x, state.z, inputs):
        arr.flags.writeable = False
    return state, inputs


@pytest.fixture(scope="session")
def day():
    from agents.training import validation_scenarios

    return validation_scenarios()[0]


@pytest.fixture(scope="session")
def train_days():
    from agents.training import training_scenarios

    return training_scenarios()[:30]


@pytest.fixture(scope="session")
def references(params, day):
    from agents import validation

    return validation.day_references(params, [day], bound=False)


@pytest.fixture(scope="session")
def direct_run(day, train_days, references):
    from agents.training import train

    return train(**short_training(), seed=0, train_scenarios=train_days, eval_scenarios=[day], references=references)


@pytest.fixture
def registered():
    """``registered(name, target_or_entry, seeded=False)`` registers a controller for one test only."""
    from benchmark.controller import register_controller, unregister_controller

    names: list[str] = []

    def register(name, target, seeded: bool = False) -> None:
        register_controller(name, target, seeded)
        names.append(name)

    yield register
    for name in names:
        unregister_controller(name)
