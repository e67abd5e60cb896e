"""The suite's on-disk cache: where derived artefacts (an identified SBM, the compiled plant) are kept between
processes, and the one atomic write they share."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]
CACHE_ENV = "ASU_BENCH_CACHE"


def cache_directory(option: str = "", store_path: str | None = None) -> Path:
    """The option if given, else $ASU_BENCH_CACHE, else cache/ next to the result store in use, else
    results/cache/ under the project root."""
    if option:
        return Path(option)
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    return Path(store_path).resolve().parent / "cache" if store_path else PROJECT_ROOT / "results" / "cache"


def write_atomically(path: Path, text: str) -> bool:
    """Write ``text`` to ``path`` through a temporary file, so a concurrent reader never sees half a file; False
    where the location is not writable (the artefact is then rebuilt next time)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError:
        return False
    return True
