"""Timings run as a training worker runs: NumPy's BLAS on one thread (a second one spins on a busy 2-core machine
and made an LMPC decision 24-32 ms instead of 7-10 ms)."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="session")
def one_blas_thread():
    with threadpool_limits(limits=1, user_api="blas"):
        yield
