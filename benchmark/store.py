"""The result store: one SQLite file in WAL mode.

Results are content-addressed: a cell's hash covers the controller and its options, the scenario, the seed, the
plant parameters and the code, so a finished cell is never computed twice, in any run. A run is a named set of
cells, trainings and a manifest. Trainings are content-addressed the same way (`benchmark.training`): a run links
(controller, seed) to the training whose policy it plays. A training keeps the identity its hash is the hash of, so
one brought from another store (`benchmark.policies`: export and import) can be checked. Every finished cell or
training is written in its own transaction: an interrupted run loses at most the work in flight.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import closing, contextmanager
from pathlib import Path

import pandas as pd

from benchmark.identity import dumps
from benchmark.records import TRAJECTORY_COLUMNS, CellRecord, StoredTraining, TrainedPolicy, TrainingRecord
from benchmark.store_schema import (
    ANY,
    SCHEMA,
    TRAINING_COLUMNS_ADDED,
    column_type,
    curve_frame,
    finite_or_none,
    json_list,
    sql_value,
)

DEFAULT_STORE = Path("results") / "benchmark.db"

# A `trainings` row with its columns named: a store made by an older version has its added columns elsewhere.
_TRAINING_COLUMNS = ("training_hash", "controller", "seed", "status", "error", "algo", "policy", "meta", "curve",
                     "wall_time_s", "created_at", *TRAINING_COLUMNS_ADDED)
_INSERT_TRAINING = (f"INSERT OR REPLACE INTO trainings ({', '.join(_TRAINING_COLUMNS)}) "
                    f"VALUES ({', '.join('?' * len(_TRAINING_COLUMNS))})")


class StoreError(ValueError):
    """The result store cannot be used: missing, not a store, damaged or not writable (the message says which)."""


class Store:
    """Thin, transactional access to the result database.

    ``read_only`` (what `show`, `list`, `export` and `report` use): the store must exist and is never created or
    changed. Every SQLite failure surfaces as a `StoreError` naming the file and what is wrong with it.
    """

    def __init__(self, path: str | Path = DEFAULT_STORE, read_only: bool = False) -> None:
        self.path = Path(path)
        self.read_only = read_only
        if self.path.is_dir():
            raise StoreError(f"result store {self.path} is a directory; give the path of a database file")
        if read_only:
            if not self.path.is_file():
                raise StoreError(f"no result store at {self.path}: run `python -m benchmark run ...` first, or give "
                                 "--store PATH")
            with self._guard(), closing(self._connect()) as con:
                con.execute("SELECT run_id FROM runs LIMIT 1").fetchall()
            return
        with self._guard():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with closing(self._connect()) as con, con:
                con.execute("PRAGMA journal_mode=WAL")
                columns = ",\n    ".join(column_type(c) for c in TRAJECTORY_COLUMNS)
                con.executescript(SCHEMA.format(trajectory_columns=columns))
                # A store made by an older version lacks newer trajectory columns; add them (NULL for old rows).
                present = {row[1] for row in con.execute("PRAGMA table_info(trajectories)")}
                for name in TRAJECTORY_COLUMNS:
                    if name not in present:
                        con.execute(f"ALTER TABLE trajectories ADD COLUMN {column_type(name)}")
                present = self._training_columns(con)
                for name in TRAINING_COLUMNS_ADDED:
                    if name not in present:
                        con.execute(f"ALTER TABLE trainings ADD COLUMN {name} TEXT")

    def remove_if_unused(self) -> None:
        """Delete the store's files if it holds no run (a run that stopped at a configuration error leaves no
        empty store behind)."""
        if self.read_only or not self.runs().empty:
            return
        for suffix in ("", "-wal", "-shm"):
            Path(f"{self.path}{suffix}").unlink(missing_ok=True)

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """SQLite's and the file system's errors as one clear StoreError."""
        try:
            yield
        except sqlite3.OperationalError as err:
            text = str(err)
            if "readonly" in text or "read-only" in text:
                raise StoreError(f"result store {self.path} is read-only here ({text}): copy it somewhere writable "
                                 "or give --store PATH") from err
            if "no such table" in text:
                raise StoreError(f"{self.path} is an SQLite database but not a result store ({text})") from err
            raise StoreError(f"result store {self.path}: {text}") from err
        except sqlite3.DatabaseError as err:
            raise StoreError(f"{self.path} is not a result store or is damaged ({err}); move it away or give "
                             "--store PATH") from err
        except PermissionError as err:
            raise StoreError(f"result store {self.path}: {err.strerror}") from err

    @staticmethod
    def _training_columns(con: sqlite3.Connection) -> set[str]:
        return {row[1] for row in con.execute("PRAGMA table_info(trainings)")}

    def _connect(self) -> sqlite3.Connection:
        if self.read_only:
            con = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=60.0)
        else:
            con = sqlite3.connect(self.path, timeout=60.0)
        con.execute("PRAGMA foreign_keys=ON")
        return con

    # --- runs ---
    def ensure_run(self, run_id: str, manifest: Mapping[str, object], replace_manifest: bool = True) -> None:
        """Create the run, or keep it (running again with the same id adds cells to it).

        An existing run's manifest is replaced by the newest invocation's (its versions are the ones that
        computed the newest cells) unless ``replace_manifest`` is False.
        """
        update = "DO UPDATE SET manifest = excluded.manifest" if replace_manifest else "DO NOTHING"
        with closing(self._connect()) as con, con:
            con.execute(
                f"INSERT INTO runs (run_id, created_at, manifest) VALUES (?, ?, ?) ON CONFLICT(run_id) {update}",
                (run_id, time.time(), dumps(manifest)),
            )

    def runs(self) -> pd.DataFrame:
        with closing(self._connect()) as con:
            return pd.read_sql_query(
                "SELECT r.run_id, r.created_at, COUNT(c.cell_hash) AS cells FROM runs r "
                "LEFT JOIN run_cells c ON c.run_id = r.run_id GROUP BY r.run_id ORDER BY r.created_at",
                con,
            )

    def latest_run(self) -> str | None:
        """The newest run that holds at least one cell (an attempt that failed before its first cell is skipped)."""
        with closing(self._connect()) as con:
            row = con.execute(
                "SELECT run_id FROM runs WHERE run_id IN (SELECT run_id FROM run_cells) "
                "ORDER BY created_at DESC LIMIT 1"
            ).fetchone()
        return row[0] if row else None

    def manifest(self, run_id: str) -> dict:
        with closing(self._connect()) as con:
            row = con.execute("SELECT manifest FROM runs WHERE run_id = ?", (run_id,)).fetchone()
        if row is None:
            raise KeyError(self._unknown_run(run_id))
        return json.loads(row[0])

    def require_run(self, run_id: str) -> None:
        self.manifest(run_id)

    def _unknown_run(self, run_id: str) -> str:
        known = ", ".join(self.runs()["run_id"]) or "none"
        return f"no run {run_id!r} in {self.path}; stored runs: {known}"

    # --- cells ---
    def ok_cell_hashes(self, hashes: Iterable[str]) -> set[str]:
        """Which of these cells are already finished successfully (in any run)."""
        with closing(self._connect()) as con:
            rows = con.execute(f"SELECT cell_hash FROM results WHERE status = 'ok' AND cell_hash IN {ANY}",
                               (json_list(hashes),))
            return {r[0] for r in rows}

    def write_cell(self, record: CellRecord, run_id: str | None) -> None:
        """Write one finished cell (and link it to the run) in a single transaction.

        A failed result never replaces a finished one: two runs on one store may compute the same cell at once
        (each reads the store when it plans), and the cell's result is a function of its identity, so the second
        ok write is the same result again, while a failure there (e.g. the other run was interrupted) is dropped.
        """
        traj = record.trajectory.loc[:, list(TRAJECTORY_COLUMNS)]
        with closing(self._connect()) as con, con:
            con.execute("BEGIN IMMEDIATE")  # the check below and the write are one step for concurrent writers
            existing = con.execute("SELECT status FROM results WHERE cell_hash = ?", (record.cell_hash,)).fetchone()
            if existing is not None and existing[0] == "ok" and record.status != "ok":
                if run_id is not None:
                    self._link(con, run_id, record.cell_hash)
                return
            con.execute("DELETE FROM trajectories WHERE cell_hash = ?", (record.cell_hash,))
            con.execute(
                "INSERT OR REPLACE INTO results (cell_hash, controller, scenario, scenario_hash, seed, config, "
                "status, error, wall_time_s, kpis, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    record.cell_hash, record.controller, record.scenario, record.scenario_hash, record.seed,
                    dumps(record.config), record.status, record.error, record.wall_time_s,
                    dumps(record.kpis), time.time(),
                ),
            )
            marks = ",".join("?" * (len(TRAJECTORY_COLUMNS) + 1))
            con.executemany(
                f"INSERT INTO trajectories (cell_hash, {', '.join(TRAJECTORY_COLUMNS)}) VALUES ({marks})",
                ((record.cell_hash, *(sql_value(v) for v in row)) for row in traj.itertuples(index=False)),
            )
            if run_id is not None:
                self._link(con, run_id, record.cell_hash)

    def link_cells(self, run_id: str, hashes: Iterable[str]) -> None:
        with closing(self._connect()) as con, con:
            for h in hashes:
                self._link(con, run_id, h)

    @staticmethod
    def _link(con: sqlite3.Connection, run_id: str, cell_hash: str) -> None:
        """Add a cell to a run, replacing the run's older result of the same cell: same controller, options, day
        name, forecast and seed, from older code, with a policy trained anew or on a day whose prices changed
        since (so a run never counts a day twice). What it replaces is kept in ``run_superseded``."""
        same = (
            "SELECT old.cell_hash FROM results old JOIN results new ON new.cell_hash = ?"
            " WHERE old.cell_hash != new.cell_hash AND old.controller = new.controller"
            " AND old.scenario = new.scenario AND old.seed = new.seed"
            " AND json_extract(old.config, '$.options') IS json_extract(new.config, '$.options')"
            " AND json_extract(old.config, '$.forecast') IS json_extract(new.config, '$.forecast')"
        )
        now = time.time()
        con.execute(
            "INSERT OR REPLACE INTO run_superseded (run_id, cell_hash, replaced_by, replaced_at) "
            f"SELECT ?, cell_hash, ?, ? FROM run_cells WHERE run_id = ? AND cell_hash IN ({same})",
            (run_id, cell_hash, now, run_id, cell_hash),
        )
        con.execute(f"DELETE FROM run_cells WHERE run_id = ? AND cell_hash IN ({same})", (run_id, cell_hash))
        # A cell that comes back (say, the prices were corrected back) is no longer superseded.
        con.execute("DELETE FROM run_superseded WHERE run_id = ? AND cell_hash = ?", (run_id, cell_hash))
        con.execute(
            "INSERT OR IGNORE INTO run_cells (run_id, cell_hash, added_at) VALUES (?, ?, ?)",
            (run_id, cell_hash, now),
        )

    def changed_days(self, run_id: str) -> pd.DataFrame:
        """The run's days whose content changed under the same name: scenario, controller, seed, the old and new
        scenario hashes, when (one row per replaced cell whose day's prices or settings differ). A store written
        before cells were replaced, read without writing, has no such table: nothing in it was replaced."""
        with closing(self._connect()) as con:
            exists = "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'run_superseded'"
            if not con.execute(exists).fetchone():
                return pd.DataFrame(columns=["scenario", "controller", "seed", "old_scenario_hash",
                                             "new_scenario_hash", "replaced_at"])
            return pd.read_sql_query(
                "SELECT new.scenario, new.controller, new.seed, old.scenario_hash AS old_scenario_hash, "
                "new.scenario_hash AS new_scenario_hash, s.replaced_at FROM run_superseded s "
                "JOIN results old ON old.cell_hash = s.cell_hash JOIN results new ON new.cell_hash = s.replaced_by "
                "WHERE s.run_id = ? AND old.scenario_hash != new.scenario_hash "
                "ORDER BY new.scenario, new.controller, new.seed", con, params=[run_id])

    def link_references(self, run_id: str, rows: Iterable[tuple[str, str, str]]) -> None:
        """Record (scenario_hash, role, cell_hash): the cell that plays ``role`` (reference, nominal, bound) for
        the run's cells on that scenario. Reference cells belong to no run: they are shared by every run."""
        with closing(self._connect()) as con, con:
            con.executemany(
                "INSERT OR REPLACE INTO run_references (run_id, scenario_hash, role, cell_hash) VALUES (?, ?, ?, ?)",
                ((run_id, *row) for row in rows),
            )

    def references(self, run_id: str) -> pd.DataFrame:
        """One row per (scenario_hash, role) of the run with that reference cell's status and KPIs."""
        with closing(self._connect()) as con:
            links = pd.read_sql_query(
                "SELECT scenario_hash AS play_scenario_hash, role, cell_hash FROM run_references WHERE run_id = ?",
                con, params=[run_id],
            )
        cells = self.cells(hashes=links["cell_hash"]) if len(links) else pd.DataFrame(columns=["cell_hash"])
        return links.merge(cells.drop(columns=["scenario_hash"], errors="ignore"), on="cell_hash", how="left")

    def cells(self, run_id: str | None = None, hashes: Iterable[str] | None = None) -> pd.DataFrame:
        """One row per cell with its KPIs flattened into columns."""
        query = (
            "SELECT r.cell_hash, r.controller, r.scenario, r.scenario_hash, r.seed, r.config, r.status, "
            "r.error, r.wall_time_s, r.kpis, r.created_at FROM results r"
        )
        args: list[object] = []
        if run_id is not None:
            self.require_run(run_id)
            query += " JOIN run_cells c ON c.cell_hash = r.cell_hash WHERE c.run_id = ?"
            args.append(run_id)
        if hashes is not None:  # selected in SQL: reading every stored result to keep a few is wasted I/O
            query += (" AND" if run_id is not None else " WHERE") + f" r.cell_hash IN {ANY}"
            args.append(json_list(hashes))
        with closing(self._connect()) as con:
            frame = pd.read_sql_query(query + " ORDER BY r.controller, r.scenario, r.seed", con, params=args)
        kpis = pd.DataFrame([json.loads(k) for k in frame["kpis"]], index=frame.index)
        return pd.concat([frame.drop(columns=["kpis"]), kpis], axis=1)

    def trajectories(self, run_id: str) -> pd.DataFrame:
        self.require_run(run_id)
        with closing(self._connect()) as con:
            return pd.read_sql_query(
                "SELECT r.controller, r.scenario, r.seed, t.* FROM trajectories t "
                "JOIN results r ON r.cell_hash = t.cell_hash "
                "JOIN run_cells c ON c.cell_hash = t.cell_hash WHERE c.run_id = ? "
                "ORDER BY r.controller, r.scenario, r.seed, t.step",
                con,
                params=[run_id],
            ).drop(columns=["cell_hash"])

    # --- trainings ---
    def write_training(self, record: TrainingRecord, run_id: str | None) -> None:
        """Write one finished training (and link it to the run); like cells, a failure never replaces an ok."""
        # Valid JSON (null, not NaN), so SQLite's own JSON functions can read the stored curves.
        curve = [{k: finite_or_none(v) for k, v in row.items()} for row in record.curve.to_dict(orient="records")]
        with closing(self._connect()) as con, con:
            con.execute("BEGIN IMMEDIATE")
            existing = con.execute("SELECT status FROM trainings WHERE training_hash = ?",
                                   (record.training_hash,)).fetchone()
            if not (existing is not None and existing[0] == "ok" and record.status != "ok"):
                con.execute(_INSERT_TRAINING, (
                    record.training_hash, record.agent, record.seed, record.status, record.error, record.algo,
                    record.policy, dumps(record.meta), dumps(curve), record.wall_time_s, time.time(),
                    dumps(record.identity) if record.identity else None, None))
            if run_id is not None:
                self._link_training(con, run_id, record.agent, record.seed, record.training_hash)

    def link_trainings(self, run_id: str, rows: Iterable[tuple[str, int, str]]) -> None:
        """Make (controller, seed, training hash) the run's trainings."""
        with closing(self._connect()) as con, con:
            for controller, seed, training_hash in rows:
                self._link_training(con, run_id, controller, seed, training_hash)

    @staticmethod
    def _link_training(con: sqlite3.Connection, run_id: str, controller: str, seed: int, training_hash: str) -> None:
        con.execute("INSERT OR REPLACE INTO run_trainings VALUES (?, ?, ?, ?, ?)",
                    (run_id, controller, seed, training_hash, time.time()))

    def ok_training_hashes(self, hashes: Iterable[str]) -> set[str]:
        """Which of these trainings are finished (in any run)."""
        with closing(self._connect()) as con:
            rows = con.execute(f"SELECT training_hash FROM trainings WHERE status = 'ok' AND training_hash IN {ANY}",
                               (json_list(hashes),))
            return {r[0] for r in rows}

    def failed_trainings(self, hashes: Iterable[str]) -> dict[str, str]:
        """Training hash -> error, of those of these trainings that are stored as failed."""
        with closing(self._connect()) as con:
            rows = con.execute(f"SELECT training_hash, error FROM trainings WHERE status != 'ok' AND training_hash IN "
                               f"{ANY}", (json_list(hashes),))
            return {h: str(e) for h, e in rows}

    def trained_policy(self, training_hash: str) -> TrainedPolicy | None:
        """The policy of a finished training, or None."""
        with closing(self._connect()) as con:
            row = con.execute("SELECT algo, policy, meta FROM trainings WHERE training_hash = ? AND status = 'ok'",
                              (training_hash,)).fetchone()
        return TrainedPolicy(training_hash, row[0], bytes(row[1]), json.loads(row[2])) if row else None

    def stored_trainings(self, run_id: str) -> list[StoredTraining]:
        """The run's finished trainings as the store keeps them, policy bytes included (what `export --policies`
        writes). A store written before trainings kept their identity, read without writing, has no such columns:
        its trainings have none."""
        self.require_run(run_id)
        with closing(self._connect()) as con:
            present = self._training_columns(con)
            added = ", ".join(f"t.{c}" if c in present else f"NULL AS {c}" for c in TRAINING_COLUMNS_ADDED)
            rows = con.execute(
                "SELECT t.training_hash, t.controller, t.seed, t.algo, t.policy, t.meta, t.curve, t.wall_time_s, "
                f"t.created_at, {added} FROM run_trainings r JOIN trainings t ON t.training_hash = r.training_hash "
                "WHERE r.run_id = ? AND t.status = 'ok' ORDER BY r.controller, r.seed", (run_id,)).fetchall()
        return [StoredTraining(h, controller, seed, algo, bytes(policy), json.loads(meta), json.loads(curve), wall,
                               created, json.loads(identity) if identity else None,
                               json.loads(origin) if origin else None)
                for h, controller, seed, algo, policy, meta, curve, wall, created, identity, origin in rows]

    def add_trainings(self, trainings: Sequence[StoredTraining]) -> list[str]:
        """Add finished trainings made elsewhere (`import`), all or none in one transaction: one already finished here
        with the same policy bytes is left as it is, one finished here with other bytes stops the whole addition
        (nothing is written), one stored here as failed is replaced. Returns the hashes added."""
        added = []
        with closing(self._connect()) as con, con:
            con.execute("BEGIN IMMEDIATE")  # the checks and the writes are one step for concurrent writers
            for t in trainings:
                row = con.execute("SELECT status, policy FROM trainings WHERE training_hash = ?",
                                  (t.training_hash,)).fetchone()
                if row is not None and row[0] == "ok":
                    if bytes(row[1]) != t.policy:
                        here, there = (hashlib.sha256(b).hexdigest()[:16] for b in (bytes(row[1]), t.policy))
                        raise ValueError(
                            f"training {t.training_hash} ({t.controller} seed {t.seed}) is already in {self.path} "
                            f"with a different policy (sha256 {here} here, {there} imported): the same training "
                            "trained twice gave two policies; nothing was imported")
                    continue
                con.execute(_INSERT_TRAINING, (
                    t.training_hash, t.controller, t.seed, "ok", None, t.algo, t.policy, dumps(t.meta),
                    dumps(t.curve), t.wall_time_s, t.created_at, dumps(t.identity) if t.identity else None,
                    dumps(t.origin) if t.origin else None))
                added.append(t.training_hash)
        return added

    def cell_wall_times(self) -> pd.DataFrame:
        """controller, wall_time_s of every finished cell (for time estimates)."""
        with closing(self._connect()) as con:
            return pd.read_sql_query("SELECT controller, wall_time_s FROM results WHERE status = 'ok'", con)

    def training_wall_times(self) -> pd.DataFrame:
        """controller, steps, wall_time_s of every finished training (for time estimates)."""
        with closing(self._connect()) as con:
            frame = pd.read_sql_query("SELECT controller, meta, wall_time_s FROM trainings WHERE status = 'ok'", con)
        frame["steps"] = [json.loads(m).get("timesteps", math.nan) for m in frame["meta"]]
        return frame.drop(columns=["meta"])

    def _run_trainings(self, run_id: str) -> pd.DataFrame:
        with closing(self._connect()) as con:
            return pd.read_sql_query(
                "SELECT r.controller, r.seed, t.training_hash, t.status, t.error, t.algo, t.meta, t.curve, "
                "t.wall_time_s, t.created_at FROM run_trainings r JOIN trainings t "
                "ON t.training_hash = r.training_hash WHERE r.run_id = ? ORDER BY r.controller, r.seed",
                con, params=[run_id])

    def learning_curves(self, run_id: str) -> pd.DataFrame:
        """One row per evaluation of every training of the run: controller, seed, timesteps, then the curve's
        columns (eval_capture_pct, eval_return, ...)."""
        frames = [curve_frame(row.curve).assign(controller=row.controller, seed=row.seed)
                  for row in self._run_trainings(run_id).itertuples() if row.status == "ok"]
        frames = [f for f in frames if not f.empty]
        first = ["controller", "seed", "timesteps", "eval_return"]  # the data contract's order (README)
        if not frames:
            return pd.DataFrame(columns=first)
        curves = pd.concat(frames, ignore_index=True)
        return curves[[c for c in first if c in curves] + [c for c in curves.columns if c not in first]]

    def policies(self, run_id: str) -> pd.DataFrame:
        """The run's trained policies: controller, seed, training_hash, algo, meta (JSON), wall time, created_at."""
        frame = self._run_trainings(run_id)
        return frame[frame["status"] == "ok"].drop(columns=["curve", "status", "error"]).reset_index(drop=True)
