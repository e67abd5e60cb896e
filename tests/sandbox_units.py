"""Units of work for the sandbox tests, in a module of their own so that a worker imports nothing heavy."""

from __future__ import annotations

import os
import signal
import sys
import time


def behave(how: str) -> str:
    if how == "raise":
        raise RuntimeError("raised on purpose")
    if how == "exit":
        sys.exit(0)
    if how == "os_exit":
        os._exit(3)
    if how == "crash":
        os.kill(os.getpid(), signal.SIGSEGV)
    if how == "hang":
        time.sleep(3600)
    return f"{how} from {os.getpid()}"


def blas_threads(_: object) -> set[int]:
    """The thread counts of the BLAS libraries of NumPy and SciPy (the plant's and the LMPC's) in this process."""
    import numpy  # noqa: F401  (loads the BLAS threadpoolctl then reports)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    return {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}
