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
