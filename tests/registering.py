"""Registering test controllers for a block of tests (the `registered` fixture of conftest.py does it for one)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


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
