"""The identified SBM cached in-process and on disk (JSON), keyed by plant, LMPC options, demand and code version."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from functools import cache
from pathlib import Path

from baselines.lmpc import LmpcOptions
from baselines.sbm import identification
from baselines.sbm.model import SbmModel
from benchmark.identity import code_version
from benchmark.plant import PlantParameters

PROJECT_ROOT = Path(__file__).resolve().parents[2]
CACHE_ENV = "ASU_BENCH_CACHE"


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


def cache_directory(option: str = "", store_path: str | None = None) -> Path:
    """The option if given, else $ASU_BENCH_CACHE, else cache/ next to the result store in use, else
    results/cache/ under the project root."""
    if option:
        return Path(option)
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    return Path(store_path).resolve().parent / "cache" if store_path else PROJECT_ROOT / "results" / "cache"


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
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(model.to_dict(), indent=1))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache location only costs a re-identification next time
    return model
