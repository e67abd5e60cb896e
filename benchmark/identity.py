"""Identities: the suite's code version (part of every cell's and training's, so cached results are never stale)
and the canonical JSON that identities are hashed from and the store writes."""

from __future__ import annotations

import hashlib
import json
from functools import cache
from pathlib import Path

import numpy as np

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


def _json_default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps(obj: object) -> str:
    """Canonical JSON (sorted keys, NumPy values as plain numbers): equal content, equal text, equal hash."""
    return json.dumps(obj, sort_keys=True, default=_json_default)
