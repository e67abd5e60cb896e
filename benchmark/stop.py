"""The run's stop request: set by its Ctrl-C / SIGTERM handler (`benchmark.executors.signals_stop_the_run`).

Solvers (CasADi's integrator, Ipopt) catch the KeyboardInterrupt the handler raises and report a failed solve, so
every loop that must stop within a step (the episode, a training, the runner) checks this flag instead. It lives
apart from the episode so that what only reads results (the CLI's `show`) need not import the plant to know it.
"""

import threading

STOP_REQUESTED = threading.Event()
