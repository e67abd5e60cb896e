"""A run's trained policies exported and imported into another store, where `run` finds them trained and plays
them: the same records and bytes, the same KPIs; and every file `import` must refuse, refused with its reason and
the target store left as it was."""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
import zipfile
from contextlib import closing
from pathlib import Path

import pytest

from benchmark import cli
from benchmark.experiment import load_experiment
from benchmark.identity import identity_hash
from benchmark.plan import plan_run
from benchmark.policies import POLICY, RECORD
from benchmark.store import Store
from benchmark.store_schema import TRAINING_COLUMNS_ADDED

# A real direct-RL training of two steps (one gradient step), validated on one day without the bound, then played
# on one day: a few seconds.
EXPERIMENT = """name = "replay"
scenarios = ["epex_da/2024-03-10"]
seeds = [0]
[bound]
controller = "none"
[training]
steps = 2
eval_every = 1000
bound = false
train_days = "epex_da/2023-03-01"
validation_days = "epex_da/2023-03-02"
algo_kwargs = { learning_starts = 1 }
[controllers.direct_rl]
"""


def _run(experiment: Path, store: Path, *extra: str) -> int:
    return cli.main(["run", "--experiment", str(experiment), "--store", str(store), "--executor", "inline",
                     *extra])


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(experiment file, the store that trained and played it, the directory of its exported policies)."""
    root = tmp_path_factory.mktemp("trained")
    experiment, store = root / "replay.toml", root / "source.db"
    experiment.write_text(EXPERIMENT)
    assert _run(experiment, store) == 0
    assert cli.main(["export", "replay", "--policies", str(root / "policies"), "--store", str(store)]) == 0
    return experiment, store, root / "policies"


def _export_file(trained) -> Path:
    (path,) = trained[2].glob("*.zip")
    return path


def _rows(store: Path) -> list[tuple]:
    """Every column of every training but where it came from (the import stamps its origin)."""
    with closing(sqlite3.connect(store)) as con:
        return con.execute("SELECT training_hash, controller, seed, status, error, algo, policy, meta, curve, "
                           "wall_time_s, created_at, identity FROM trainings ORDER BY training_hash").fetchall()


def _copy_store(source: Path, target: Path) -> Path:
    with closing(sqlite3.connect(source)) as con, closing(sqlite3.connect(target)) as copy:
        con.backup(copy)
    return target


def _contents(store: Path) -> list[str]:
    with closing(sqlite3.connect(store)) as con:
        return list(con.iterdump())


def _forge(source: Path, target: Path, policy: bytes | None = None, rehash: bool = True, **identity) -> Path:
    """A copy of an export file with its identity changed and its policy replaced; ``rehash`` makes its training
    hash that of the new identity (a consistent file of another training) or leaves it (an altered file)."""
    with zipfile.ZipFile(source) as archive:
        record, old_policy = json.loads(archive.read(RECORD)), archive.read(POLICY)
    policy = old_policy if policy is None else policy
    record["identity"] = {**record["identity"], **identity}
    record["seed"] = record["identity"]["seed"]
    if rehash:
        record["training_hash"] = identity_hash(record["identity"])
    record["policy_sha256"] = hashlib.sha256(policy).hexdigest()
    with zipfile.ZipFile(target, "w") as archive:
        archive.writestr(RECORD, json.dumps(record))
        archive.writestr(POLICY, policy)
    return target


def test_imported_policies_are_the_same_records_and_bytes_and_the_plan_finds_them_trained(trained, tmp_path, capsys):
    experiment, source, policies = trained
    target = tmp_path / "target.db"
    capsys.readouterr()
    assert cli.main(["import", str(policies), "--store", str(target)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"imported direct_rl seed 0 \(training \w+\), trained on .+ torch", out), out
    assert _rows(target) == _rows(source) and len(_rows(target)) == 1
    hashes = {row[0] for row in _rows(source)}
    plan = plan_run(load_experiment(experiment), Store(target), "replay")
    assert {t.training_hash for t in plan.trainings.values()} == hashes == plan.done_trainings
    assert _run(experiment, target, "--dry-run") == 0
    assert re.search(r"training\s+direct_rl \(TD3, 2 steps\)\s+1\s+1\s+0", capsys.readouterr().out)
    # Importing again changes nothing.
    before = _contents(target)
    assert cli.main(["import", str(policies), "--store", str(target)]) == 0
    assert "0 imported" in capsys.readouterr().out and _contents(target) == before


def test_a_run_on_the_imported_store_plays_the_policy_it_would_have_trained_with_the_same_kpis(trained, tmp_path):
    experiment, source, policies = trained
    target = tmp_path / "target.db"
    assert cli.main(["import", str(policies), "--store", str(target)]) == 0
    assert _run(experiment, target) == 0
    cells = {path: Store(path).cells("replay").set_index("controller").loc["direct_rl"] for path in (source, target)}
    assert cells[target]["cell_hash"] == cells[source]["cell_hash"]
    # Everything but the times (wall clock, decision times) is the same.
    kpis = [c.drop(["created_at", "wall_time_s", "solve_p50_s", "solve_p95_s", "solve_max_s"]) for c in
            cells.values()]
    assert kpis[0].equals(kpis[1])
    assert Store(target).policies("replay")["created_at"].tolist() == Store(source).policies("replay")[
        "created_at"].tolist()  # played, not trained again
    # Exported again from there, it still says where it was trained, not where it was played.
    assert cli.main(["export", "replay", "--policies", str(tmp_path / "again"), "--store", str(target)]) == 0
    (again,) = (tmp_path / "again").glob("*.zip")
    trained_on = [json.loads(zipfile.ZipFile(p).read(RECORD))["trained_on"] for p in (_export_file(trained), again)]
    assert trained_on[0] == trained_on[1] and trained_on[0]["run"] == "replay"


def test_a_store_from_before_identities_were_kept_exports_the_identity_its_run_gives(trained, tmp_path, capsys):
    old = _copy_store(trained[1], tmp_path / "old.db")
    with closing(sqlite3.connect(old)) as con, con:
        for column in TRAINING_COLUMNS_ADDED:
            con.execute(f"ALTER TABLE trainings DROP COLUMN {column}")
    assert cli.main(["export", "replay", "--policies", str(tmp_path / "out"), "--store", str(old)]) == 0
    (path,) = (tmp_path / "out").glob("*.zip")
    records = [json.loads(zipfile.ZipFile(p).read(RECORD)) for p in (path, _export_file(trained))]
    assert records[0]["identity"] == records[1]["identity"]
    Store(old)  # opened for writing, it gains the columns, empty for its trainings
    with closing(sqlite3.connect(old)) as con:
        assert con.execute("SELECT identity, origin FROM trainings").fetchall() == [(None, None)]
    # One the run's manifest does not give (its settings changed since) is not exported without it.
    with closing(sqlite3.connect(old)) as con, con:
        manifest = json.loads(con.execute("SELECT manifest FROM runs").fetchone()[0])
        manifest["experiment"]["training"]["spec"]["steps"] = 3
        con.execute("UPDATE runs SET manifest = ?", (json.dumps(manifest),))
    capsys.readouterr()
    assert cli.main(["export", "replay", "--policies", str(tmp_path / "none"), "--store", str(old)]) == 2
    assert "was stored before the store kept trainings' identities" in capsys.readouterr().err
    assert not list((tmp_path / "none").glob("*.zip"))


def _refused(paths: list[Path], store: Path, capsys) -> str:
    assert cli.main(["import", *map(str, paths), "--store", str(store)]) == 2
    return capsys.readouterr().err


def _zip_of(path: Path, members: dict[str, str | bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return path


def test_files_that_are_not_policy_exports_are_refused_by_name(trained, tmp_path, capsys):
    good = json.loads(zipfile.ZipFile(_export_file(trained)).read(RECORD))
    files = {
        "notes.zip": None,
        "other.zip": {"data.csv": "a,b\n"},
        "foreign.zip": {RECORD: json.dumps({"format": "something else"})},
        "future.zip": {RECORD: json.dumps({**good, "format_version": 2}), POLICY: b""},
    }
    paths = []
    for name, members in files.items():
        path = tmp_path / name
        if members is None:
            path.write_text("not a zip at all")
        else:
            _zip_of(path, members)
        paths.append(path)
    err = _refused(paths, tmp_path / "target.db", capsys)
    assert "4 of 4 file(s) refused, nothing imported" in err
    assert "notes.zip: not a policy export (not a ZIP file)" in err
    assert f"other.zip: not a policy export (a ZIP file without {RECORD})" in err
    assert "foreign.zip: not a policy export (record.json does not say format" in err
    assert "future.zip: format version 2, written by a newer version of the suite (this one reads 1)" in err
    assert not (tmp_path / "target.db").exists()  # a refused import makes no store


def test_damaged_or_truncated_files_are_refused(trained, tmp_path, capsys):
    data = _export_file(trained).read_bytes()
    (tmp_path / "truncated.zip").write_bytes(data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF  # inside the stored policy: its CRC no longer holds
    (tmp_path / "flipped.zip").write_bytes(bytes(flipped))
    record = json.loads(zipfile.ZipFile(_export_file(trained)).read(RECORD))
    _zip_of(tmp_path / "no_seed.zip", {RECORD: json.dumps({**record, "seed": "0"}), POLICY: b"x"})
    _zip_of(tmp_path / "other_bytes.zip", {RECORD: json.dumps(record), POLICY: b"not the policy"})
    err = _refused(sorted(tmp_path.glob("*.zip")), tmp_path / "target.db", capsys)
    assert re.search(r"truncated\.zip: damaged or truncated", err)
    assert re.search(r"flipped\.zip: damaged or truncated \(Bad CRC-32", err)
    assert "no_seed.zip: damaged: record.json has no valid 'seed'" in err
    assert "other_bytes.zip: damaged: policy.zip is not the policy its record names" in err


def test_a_training_hash_that_is_not_the_hash_of_its_identity_is_refused(trained, tmp_path, capsys):
    altered = _forge(_export_file(trained), tmp_path / "altered.zip", rehash=False, seed=7)
    err = _refused([altered], tmp_path / "target.db", capsys)
    assert re.search(r"altered\.zip: its training hash \w+ is not the hash of the identity it records", err)


def test_a_training_already_there_with_other_bytes_stops_the_whole_import_and_changes_nothing(trained, tmp_path,
                                                                                               capsys):
    target = _copy_store(trained[1], tmp_path / "target.db")
    before = _contents(target)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # A training the store does not have, and the store's own training with other policy bytes.
    _forge(_export_file(trained), elsewhere / "a_new.zip", seed=5)
    _forge(_export_file(trained), elsewhere / "b_same.zip", policy=b"trained on another machine")
    err = _refused([elsewhere], target, capsys)
    assert re.search(r"training \w+ \(direct_rl seed 0\) is already in .+ with a different policy \(sha256 \w+ here, "
                     r"\w+ imported\).+nothing was imported", err)
    assert _contents(target) == before


def test_a_policy_trained_by_other_code_is_imported_with_a_note_that_run_here_will_not_play_it(trained, tmp_path,
                                                                                                 capsys):
    other = _forge(_export_file(trained), tmp_path / "other.zip", code="0123456789abcdef")
    capsys.readouterr()
    assert cli.main(["import", str(other), "--store", str(tmp_path / "target.db")]) == 0
    err = capsys.readouterr().err
    assert "the policies of code version 0123456789abcdef" in err and "`run` here trains anew" in err


def test_a_manifest_from_before_the_training_table_was_split_gives_the_same_table():
    from benchmark.policies import training_table

    split = {"spec": {"steps": 200, "bound": True}, "options": {"algo": "DQN"}, "agents": {"rl_lmpc": {"steps": 5}}}
    one_table = {"steps": 200, "bound": True, "algo": "DQN", "agents": {"rl_lmpc": {"steps": 5}}}
    assert training_table(split) == training_table(one_table) == {"steps": 200, "bound": True, "algo": "DQN",
                                                                  "rl_lmpc": {"steps": 5}}
