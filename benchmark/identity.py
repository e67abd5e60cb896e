"""Identities: the suite's code version (part of every cell's and training's, so cached results are never stale),
the canonical JSON that identities are hashed from and the store writes, and the one hash of a unit of work."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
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


def content_hash(identity: Mapping[str, object]) -> str:
    """The hash of a unit of work (a cell, a training): that of its identity with the code version, so the store
    finds a result again exactly when the same code would compute it again."""
    return identity_hash({**identity, "code": code_version()})


def identity_hash(identity: Mapping[str, object]) -> str:
    """24 hex of the sha256 of an identity's canonical JSON (its code version included): what an imported policy's
    hash is checked against."""
    return hashlib.sha256(dumps(identity).encode()).hexdigest()[:24]
