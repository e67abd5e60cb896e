"""Process-wide settings the eNMPC makes for Ipopt/MUMPS: glibc's heap trimming and CasADi's OpenBLAS threads.

They change the whole process (every later solve, whoever runs it), hence one function that says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache
from pathlib import Path

import casadi as ca

from baselines.enmpc.options import EnmpcOptions


def apply_process_settings(options: EnmpcOptions) -> None:
    """Apply ``keep_heap`` and ``solver_threads`` to the whole process (see EnmpcOptions for why)."""
    if options.keep_heap:
        _keep_heap_mapped()
    if options.solver_threads is not None:
        _set_solver_blas_threads(options.solver_threads)


@cache
def _keep_heap_mapped() -> bool:
    """Serve large allocations from the heap and never trim it (glibc only; elsewhere a no-op)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    limit = 2**31 - 1
    return bool(mallopt(m_mmap_threshold, limit)) and bool(mallopt(m_trim_threshold, limit))


def _set_solver_blas_threads(threads: int) -> bool:
    """Set the thread count of CasADi's bundled OpenBLAS (a no-op where the library is not found)."""
    candidates = sorted(Path(ca.__file__).parent.glob("libcasadi-tp-openblas.so*"))
    if not candidates:
        return False
    try:
        lib = ctypes.CDLL(str(candidates[0]))
        lib.openblas_set_num_threads(int(threads))
        return int(lib.openblas_get_num_threads()) == threads
    except (OSError, AttributeError):
        return False
