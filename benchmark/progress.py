"""One progress display for a whole run: a phase at a time, units done of the phase's total, elapsed and ETA.

On a terminal a live bar per phase; in a log (stderr not a terminal) one line at most every 30 s per phase and
its last line, so a log shows the run moving; ``enabled=False`` prints nothing.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


class PhaseProgress:
    """Progress of one phase: ``advance`` by units (cells), or ``set_done`` (training steps summed across
    workers); the runner also calls ``set_done`` while it waits, so a log gets a line at least every interval."""

    def __init__(self, run: RunProgress, name: str, total: int, unit: str) -> None:
        self.run, self.name, self.total, self.unit = run, name, max(int(total), 0), unit
        self.done = 0
        self.last_note = ""
        self.started = self.last_line = time.perf_counter()
        self.bar = (tqdm(total=self.total, desc=name, unit=unit, file=run.stream, dynamic_ncols=True)
                    if run.mode == "bar" else None)

    def advance(self, n: int = 1, note: str = "") -> None:
        self.set_done(self.done + n, note)

    def set_done(self, done: int, note: str = "") -> None:
        done = min(int(done), self.total)
        if self.bar is not None:
            self.bar.update(done - self.done)
            if note:
                self.bar.set_postfix_str(note, refresh=False)
        self.done = done
        self.last_note = note or self.last_note
        if self.run.mode == "log":
            now = time.perf_counter()
            if now - self.last_line >= self.run.every_s or (self.done >= self.total and note):
                self.last_line = now
                self.run.stream.write(self.line() + "\n")
                self.run.stream.flush()

    def line(self) -> str:
        elapsed = time.perf_counter() - self.started
        eta = (f", ≈{_minutes(elapsed / self.done * (self.total - self.done))} left" if 0 < self.done < self.total
               else "")
        last = f" (last: {self.last_note})" if self.last_note else ""
        return (f"[{_minutes(self.run.elapsed())}] {self.name}: {self.done}/{self.total} {self.unit}s, "
                f"{_minutes(elapsed)} in this phase{eta}{last}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.run.durations[self.name] = self.run.durations.get(self.name, 0.0) + time.perf_counter() - self.started

    def __enter__(self) -> PhaseProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RunProgress:
    """``enabled`` None: a bar on a terminal, lines in a log; True: a bar; False: silent."""

    def __init__(self, enabled: bool | None = None, every_s: float = 30.0, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stderr
        tty = self.stream.isatty()
        self.mode = "off" if enabled is False else "bar" if enabled or tty else "log"
        self.every_s = every_s
        self.started = time.perf_counter()
        self.durations: dict[str, float] = {}  # wall seconds per phase name, in the order the phases ran

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def phase(self, name: str, total: int, unit: str = "cell") -> PhaseProgress:
        return PhaseProgress(self, name, total, unit)

    def note(self, text: str) -> None:
        """A line of its own (a trained policy, a skipped step), above a live bar."""
        if self.mode == "off":
            return
        line = f"[{_minutes(self.elapsed())}] {text}"
        if self.mode == "bar":
            tqdm.write(line, file=self.stream)
        else:
            self.stream.write(line + "\n")
            self.stream.flush()
