"""The plant's hot functions compiled to C (CasADi's JIT with gcc) and kept on disk, so a process loads them in
milliseconds instead of compiling them in seconds.

Compiled, the integrator's residual and Jacobian cost an eighth of the SX virtual machine's evaluations and a
control interval about half (docs/plant.md §0.1); trajectories are identical to the digit (tests/test_plant.py).
Where no gcc is found, the compile fails, or ``ASU_BENCH_JIT=0``, the uncompiled function is used.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import warnings
from collections.abc import Callable
from typing import Any

import casadi as ca

from benchmark.cache import cache_directory, write_atomically

JIT_ENV = "ASU_BENCH_JIT"
_JIT = {"jit": True, "compiler": "shell", "jit_options": {"compiler": "gcc", "flags": ["-O2"]},
        # The serialised function carries its compiled binary, so the disk cache holds the machine code itself.
        "jit_serialize": "embed"}


def jit_enabled() -> bool:
    return os.environ.get(JIT_ENV, "1") != "0" and shutil.which("gcc") is not None


def compiled(name: str, identity: str, build: Callable[[dict[str, Any]], ca.Function]) -> ca.Function:
    """``build(options)`` with the JIT options, loaded from the disk cache when this ``identity`` (what the function
    computes, e.g. its serialised expression graph, and its options) was compiled before; ``build({})`` without
    JIT or where compiling fails."""
    if not jit_enabled():
        return build({})
    key = hashlib.sha256(f"{ca.__version__}|{_JIT}|{identity}".encode()).hexdigest()[:24]
    path = cache_directory() / f"{name}-{key}.casadi"
    if path.is_file():
        try:
            return ca.Function.deserialize(path.read_text())
        except (OSError, RuntimeError):
            pass  # a damaged or foreign file is compiled anew below
    try:
        function = build(dict(_JIT))
    except RuntimeError as err:  # no headers, no disk space, a broken compiler: the uncompiled function serves
        warnings.warn(f"{name} not compiled ({str(err).splitlines()[-1]}); set {JIT_ENV}=0 to skip compiling",
                      RuntimeWarning, stacklevel=2)
        return build({})
    write_atomically(path, function.serialize())
    return function
