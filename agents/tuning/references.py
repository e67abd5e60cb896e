"""The validation references a study scores against: read from the result store, the missing ones computed
first by the suite's own run."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from benchmark import cli
from benchmark.experiment import BOUND_CONTROLLER, REFERENCE_CONTROLLER
from benchmark.scenarios import Scenario
from benchmark.training import MissingReferences, ValidationReference, stored_references

REFERENCE_RUN = "validation-references"  # the run that computes missing validation references


def reference_command(days: Sequence[Scenario], store_path: str | Path) -> list[str]:
    """The `python -m benchmark` arguments that compute the days' references as ordinary cells of the store."""
    return ["run", "--controller", f"{REFERENCE_CONTROLLER},{BOUND_CONTROLLER}", "--scenarios",
            ",".join(d.name for d in days), "--run-id", REFERENCE_RUN, "--store", str(store_path)]


def run_references(days: Sequence[Scenario], store_path: str | Path, executor: str, jobs: int) -> None:
    """Compute the days' references through the suite's own run (`python -m benchmark run`)."""
    code = cli.main([*reference_command(days, store_path), "--executor", executor, "--jobs", str(jobs)])
    if code == 130:
        raise KeyboardInterrupt
    if code != 0:
        raise RuntimeError(f"computing the validation references failed (exit code {code}); run `python -m "
                           f"benchmark {' '.join(reference_command(days, store_path))}` to see why")


def ensure_references(store_path: str | Path, days: Sequence[Scenario],
                      compute: Callable[[Sequence[Scenario]], None],
                      log: Callable[[str], None]) -> list[ValidationReference]:
    """The days' references from the store; the days it lacks are computed first with ``compute`` (a day whose
    reference or bound failed there stops the tuning, named)."""
    missing = list(days)
    if Path(store_path).is_file():
        try:
            return stored_references(store_path, days)
        except MissingReferences as err:
            missing = [d for d in days if d.name in err.days]
    log(f"note: {store_path} lacks the references of {len(missing)} validation day(s) "
        f"({', '.join(d.name for d in missing)}); computing them as "
        f"`python -m benchmark {' '.join(reference_command(missing, store_path))}` does")
    compute(missing)
    return stored_references(store_path, days)
