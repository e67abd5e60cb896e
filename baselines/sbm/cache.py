"""The identified SBM cached in-process and on disk (JSON), keyed by plant, LMPC options, demand and code version."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from functools import cache

from baselines.lmpc import LmpcOptions
from baselines.sbm import identification
from baselines.sbm.model import SbmModel
from benchmark.cache import CACHE_ENV, PROJECT_ROOT, cache_directory, write_atomically
from benchmark.identity import code_version
from benchmark.plant import PlantParameters

__all__ = ["CACHE_ENV", "PROJECT_ROOT", "cache_directory", "cache_key", "sbm_model"]


def cache_key(params: PlantParameters, lmpc_options: LmpcOptions, demand_mol_s: float,
              operating_point: str = "economic") -> str:
    payload = {
        "params": repr(params),
        "lmpc": asdict(lmpc_options),
        "demand_mol_s": float(demand_mol_s),
        "operating_point": operating_point,
        # The suite's code version, not a hash of the identification's own sources: those span benchmark.plant,
        # benchmark.constraints, benchmark.units and baselines.lmpc, and a narrower list goes stale silently when
        # a dependency moves; the price of the wider hash is a re-identification (seconds) after unrelated edits.
        "code": code_version(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:24]


@cache
def sbm_model(params: PlantParameters, lmpc_options: LmpcOptions, demand_mol_s: float, cache_dir: str = "",
              operating_point: str = "economic") -> SbmModel:
    """The identified SBM, from the in-process cache, the on-disk cache or a fresh identification."""
    key = cache_key(params, lmpc_options, demand_mol_s, operating_point)
    path = cache_directory(cache_dir) / f"sbm-{key}.json"
    if path.is_file():
        try:
            return SbmModel.from_dict(json.loads(path.read_text()))
        except (ValueError, TypeError, KeyError):
            pass  # a corrupt or outdated file is rebuilt below
    # Looked up on the module, so a patch of baselines.sbm.identification.identify_sbm reaches it.
    model = identification.identify_sbm(params, lmpc_options, demand_mol_s, operating_point)
    write_atomically(path, json.dumps(model.to_dict(), indent=1))  # unwritable: a re-identification next time
    return model
