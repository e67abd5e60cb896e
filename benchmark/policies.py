"""Trained policies as portable files: `export RUN --policies DIR` writes a run's, `import` adds them to another
store, where `run` then finds those trainings finished and plays them instead of training. Training is not
bit-reproducible across CPUs (torch's float kernels differ by vector extensions); playing a given policy is what
replays a result elsewhere.

One ZIP file per training, ``<controller>-seed<seed>-<training hash>.zip`` (the format: docs/architecture.md,
"Policy exports"): ``record.json``, the training's record, and ``policy.zip``, the SB3 model's bytes as stored. A
file per training can be copied, checked and imported one at a time, any ZIP tool lists it, the CRC of each member
catches a damaged or truncated copy, and SB3 loads ``policy.zip`` as it is.

Nothing here loads torch: the policy travels as bytes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import time
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmark.controller import controller_entry
from benchmark.experiment import TrainingTable
from benchmark.identity import identity_hash
from benchmark.records import StoredTraining
from benchmark.store import Store
from benchmark.training import read_training, training_identity, training_spec_identity

FORMAT = "asu-dr-bench policy export"
FORMAT_VERSION = 1
RECORD = "record.json"
POLICY = "policy.zip"
_ZIP_MAGIC = b"PK\x03\x04"

# record.json's keys and the JSON types each must have (a float may be written as an integer).
_FIELDS: dict[str, tuple[type, ...]] = {
    "training_hash": (str,), "controller": (str,), "seed": (int,), "algo": (str,), "identity": (dict,),
    "meta": (dict,), "curve": (list,), "wall_time_s": (int, float, type(None)), "created_at": (int, float),
    "policy_sha256": (str,), "trained_on": (dict,), "exported_at": (int, float),
}


class PolicyFileError(ValueError):
    """Files `import` refuses: the message names each and says why."""


# --- export ---

def export_policies(store: Store, run_id: str, directory: str | Path) -> list[Path]:
    """Write every finished training of the run into ``directory``, one file each; every training's identity is
    checked before any file is written."""
    manifest = store.manifest(run_id)
    trainings = store.stored_trainings(run_id)
    if not trainings:
        raise ValueError(f"run {run_id!r} has no trained policies to export")
    exported_at = time.time()
    records = [export_record(t, manifest, run_id, exported_at) for t in trainings]
    paths = []
    for training, record in zip(trainings, records, strict=True):
        path = Path(directory) / export_name(training)
        write_export(path, record, training.policy)
        paths.append(path)
    return paths


def export_name(training: StoredTraining) -> str:
    controller = re.sub(r"[^A-Za-z0-9_.-]", "_", training.controller)
    return f"{controller}-seed{training.seed}-{training.training_hash}.zip"


def export_record(training: StoredTraining, manifest: Mapping[str, Any], run_id: str, exported_at: float
                  ) -> dict[str, Any]:
    """record.json of one training of ``run_id``. It was trained where its origin says (an imported one) or on the
    machine of the run's manifest (the run's newest invocation)."""
    who = f"training {training.training_hash} ({training.controller} seed {training.seed}) of run {run_id!r}"
    if training.identity:
        identity = dict(training.identity)
        if identity_hash(identity) != training.training_hash:
            raise ValueError(f"{who}: its stored identity does not hash to its training hash; the store was altered")
    else:
        identity = recovered_identity(manifest, training.controller, training.seed)
        if identity is None or identity_hash(identity) != training.training_hash:
            raise ValueError(
                f"{who} was stored before the store kept trainings' identities, and the run's manifest does not "
                "give its hash with this checkout (the run went on with other [training] settings, or the trainer's "
                f"source changed since; the manifest names git {manifest.get('git')}): it cannot be exported with "
                "an identity that import could check")
    trained_on = (training.origin or {}).get("trained_on") or {
        "run": run_id, "machine": manifest.get("machine"), "git": manifest.get("git"),
        "code_version": manifest.get("code_version"), "versions": manifest.get("versions")}
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "training_hash": training.training_hash, "controller": training.controller, "seed": training.seed,
        "algo": training.algo, "identity": identity, "meta": training.meta, "curve": training.curve,
        "wall_time_s": training.wall_time_s, "created_at": training.created_at,
        "policy_sha256": hashlib.sha256(training.policy).hexdigest(), "trained_on": trained_on,
        "exported_at": exported_at,
    }


def recovered_identity(manifest: Mapping[str, Any], controller: str, seed: int) -> dict[str, Any] | None:
    """A training's identity as the run's manifest and this checkout give it, for one stored before the store kept
    identities (None when the manifest does not say enough); right only if it hashes to the training's hash."""
    experiment = manifest.get("experiment") or {}
    try:
        trainer = controller_entry(controller).trainer
        if not trainer:
            return None
        table = TrainingTable.from_mapping(training_table(experiment["training"]), "the run's manifest")
        spec, options = read_training(table, controller, trainer)
        return training_identity(controller, seed, training_spec_identity(spec, options, table.unapplied(controller)),
                                 experiment["operating_point"],
                                 experiment["inventory_price"], manifest["plant_parameters"], trainer,
                                 manifest["code_version"])
    except (KeyError, TypeError, ValueError):
        return None


def training_table(recorded: Mapping[str, Any]) -> dict[str, Any]:
    """The ``[training]`` table a manifest records: a `TrainingTable`'s suite keys, trainer keys and sub-tables, or
    (a manifest written before the two were split) one table of every key with its sub-tables under "agents"."""
    if "spec" in recorded and "options" in recorded:
        return {**recorded["spec"], **recorded["options"], **recorded.get("agents", {})}
    flat = dict(recorded)
    agents = flat.pop("agents", {})
    return {**flat, **agents}


def write_export(path: Path, record: Mapping[str, Any], policy: bytes) -> None:
    """One export file, written whole or not at all (a copy interrupted half-way is never a valid file)."""
    partial = path.with_name(path.name + ".partial")
    with zipfile.ZipFile(partial, "w") as archive:
        archive.writestr(RECORD, json.dumps(record, indent=1, sort_keys=True), compress_type=zipfile.ZIP_DEFLATED)
        archive.writestr(POLICY, policy, compress_type=zipfile.ZIP_STORED)  # already a compressed ZIP
    os.replace(partial, path)


# --- import ---

def policy_files(paths: Sequence[str | Path]) -> list[Path]:
    """The files to import: each file named, and the ``*.zip`` files of each directory named."""
    files: list[Path] = []
    for given in map(Path, paths):
        if given.is_dir():
            found = sorted(given.glob("*.zip"))
            if not found:
                raise ValueError(f"no policy exports (*.zip) in {given}: write them with `python -m benchmark "
                                 "export RUN --policies DIR`")
            files += found
        elif given.is_file():
            files.append(given)
        else:
            raise ValueError(f"no file or directory {given}")
    return files


def read_exports(files: Sequence[Path]) -> list[StoredTraining]:
    """Every file's training, checked (`read_export`); all refusals in one error, so nothing is imported unless
    every file is good. A training in two files is imported once when their policies are the same bytes."""
    trainings: dict[str, tuple[Path, StoredTraining]] = {}
    refused = []
    for path in files:
        try:
            training = read_export(path)
        except PolicyFileError as err:
            refused.append(str(err))
            continue
        first = trainings.setdefault(training.training_hash, (path, training))
        if first[1].policy != training.policy:
            refused.append(f"{path}: training {training.training_hash} is also in {first[0]} with a different "
                           "policy")
    if refused:
        raise PolicyFileError(f"{len(refused)} of {len(files)} file(s) refused, nothing imported:\n  "
                              + "\n  ".join(refused))
    return [training for _, training in trainings.values()]


def read_export(path: Path) -> StoredTraining:
    """The training of one export file, refused (`PolicyFileError`) when the file is not a policy export, is
    damaged or truncated, or its training hash is not the hash of the identity it records."""
    try:
        with zipfile.ZipFile(path) as archive:
            if RECORD not in archive.namelist():
                raise PolicyFileError(f"{path}: not a policy export (a ZIP file without {RECORD})")
            record = _record(path, archive.read(RECORD))
            if POLICY not in archive.namelist():
                raise PolicyFileError(f"{path}: damaged: {POLICY} is missing")
            policy = archive.read(POLICY)
    except (zipfile.BadZipFile, zlib.error, EOFError) as err:
        with path.open("rb") as file:
            zipped = file.read(len(_ZIP_MAGIC)) == _ZIP_MAGIC
        what = f"damaged or truncated ({err})" if zipped else "not a policy export (not a ZIP file)"
        raise PolicyFileError(f"{path}: {what}") from err
    if hashlib.sha256(policy).hexdigest() != record["policy_sha256"]:
        raise PolicyFileError(f"{path}: damaged: {POLICY} is not the policy its record names (sha256 differs)")
    identity = record["identity"]
    computed = identity_hash(identity)
    if computed != record["training_hash"]:
        raise PolicyFileError(f"{path}: its training hash {record['training_hash']} is not the hash of the identity "
                              f"it records ({computed}): the record was altered or is not the training it names")
    if (identity.get("agent"), identity.get("seed")) != (record["controller"], record["seed"]):
        raise PolicyFileError(f"{path}: it names {record['controller']} seed {record['seed']} but its identity is "
                              f"{identity.get('agent')} seed {identity.get('seed')}")
    origin = {"trained_on": record["trained_on"], "exported_at": record["exported_at"], "file": path.name}
    return StoredTraining(record["training_hash"], record["controller"], record["seed"], record["algo"], policy,
                          record["meta"], record["curve"], record["wall_time_s"], record["created_at"], identity,
                          origin)


def _record(path: Path, text: bytes) -> dict[str, Any]:
    try:
        record = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PolicyFileError(f"{path}: damaged: {RECORD} is not JSON ({err})") from err
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise PolicyFileError(f"{path}: not a policy export ({RECORD} does not say format {FORMAT!r})")
    version = record.get("format_version")
    if version != FORMAT_VERSION:
        newer = isinstance(version, int) and version > FORMAT_VERSION
        raise PolicyFileError(f"{path}: format version {version!r}" + (
            f", written by a newer version of the suite (this one reads {FORMAT_VERSION})" if newer else
            f" is not one this suite reads ({FORMAT_VERSION})"))
    for key, types in _FIELDS.items():
        value = record.get(key)
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise PolicyFileError(f"{path}: damaged: {RECORD} has no valid {key!r}")
    return record


def import_policies(store: Store, trainings: Sequence[StoredTraining]) -> list[str]:
    """Add checked trainings to the store in one transaction (`Store.add_trainings`), each origin stamped with
    the time of the import; the hashes added (the others were there already, with the same bytes)."""
    imported_at = time.time()
    return store.add_trainings([dataclasses.replace(t, origin={**(t.origin or {}), "imported_at": imported_at})
                                for t in trainings])


def trained_on_text(training: StoredTraining) -> str:
    """Where an imported training was trained, in a few words (CPU, vector extensions, torch kernels, commit)."""
    trained_on = (training.origin or {}).get("trained_on") or {}
    machine = trained_on.get("machine") or {}
    simd = ", ".join(machine.get("simd") or []) or "vector extensions not recorded"
    return (f"trained on {machine.get('cpu_model') or '?'} ({simd}; torch {machine.get('torch_cpu_capability') or '?'}"
            f"), git {trained_on.get('git') or '?'}")


def other_code(trainings: Sequence[StoredTraining], code: str) -> dict[str, str]:
    """Code version -> git commit of the trainings made by code other than ``code`` (a run of this checkout would
    not find them: a training's identity holds its code version)."""
    return {str(t.identity.get("code")): str(((t.origin or {}).get("trained_on") or {}).get("git") or "?")
            for t in trainings if t.identity and t.identity.get("code") != code}
