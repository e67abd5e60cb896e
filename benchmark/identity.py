"""The suite's code version: part of every cell's and training's identity, so cached results are never stale."""

from __future__ import annotations

import hashlib
from functools import cache
from pathlib import Path

_PACKAGES = ("benchmark", "baselines", "agents")


@cache
def code_version() -> str:
    """Hash of the suite's source (any code change makes new cells)."""
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]
