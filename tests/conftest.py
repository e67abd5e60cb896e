"""Shared fixtures: the default plant parameters and its nominal steady state (built once per session)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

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


@contextmanager
def controllers_registered(**targets: str | tuple[str, bool]) -> Iterator[None]:
    """Register name=target (or name=(target, seeded)) for the duration of the block; for module fixtures."""
    from benchmark.controller import register_controller, unregister_controller

    for name, target in targets.items():
        register_controller(name, *(target if isinstance(target, tuple) else (target,)))
    try:
        yield
    finally:
        for name in targets:
            unregister_controller(name)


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
