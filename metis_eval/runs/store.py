"""The results store: one SQLite database (WAL) per run directory, one row per finished scene.

A row is committed the moment its scene's result reaches the writer, so a run killed at any
point keeps every finished scene and a rerun skips them (a rerun retries the harness's own
failures, see :func:`scenes_to_rerun`). Each row carries the sha256 of its own content, so
``metis-eval verify`` notices a row edited by hand.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import sqlite3
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 4  # 2: rows carry the protocol; 3: and the scene file's sha256; 4: the task and its details
RETRIED_BY_DEFAULT = ("sim_error", "timeout")  # the harness's failures, or a slow moment: worth another try
DB_NAME = "results.sqlite"

_COLUMNS = (
    "config_hash",
    "scene_id",
    "scenario_type",
    "scenario_hash",
    "file_sha256",
    "checkpoint_sha256",
    "agent",
    "suite",
    "mode",
    "traffic",
    "protocol",
    "outcome",
    "error",
    "epdms",
    "pdms",
    "subscores",
    "stages",
    "recording",
    "attempts",
    "wall_s",
    "task",
    "details",
    "row_sha256",
)
_ADDED_IN_4 = {"task": "'drive'", "details": "'{}'"}  # columns a version-3 store gets, with their defaults


@dataclasses.dataclass(frozen=True)
class SceneRow:
    """One scene's result as stored.

    Attributes:
        config_hash: The run config's hash (``ScoreConfig.config_hash``).
        scene_id: Scene id.
        scenario_type: Its type tag.
        scenario_hash: Content hash of the scene that was driven ('' if it could not be read).
        file_sha256: sha256 of the scene file's bytes when the scene ran ('' if there was no
            file), so a resumed run can tell a repaired file from the one that failed.
        checkpoint_sha256: Weights digest ('' for agents without weights).
        agent, suite, mode, traffic, protocol: What ran.
        outcome: Typed outcome (``scored`` or a failure kind).
        error: The failure message ('' when scored).
        epdms, pdms: Scene scores (0 unless scored).
        subscores: Headline sub-scores (stage 1).
        stages: Per-stage ``{"stage", "epdms", "pdms", "subscores"}``.
        recording: The MCAP file relative to the run directory ('' if none).
        attempts: How many times the scene was started (a crashed worker's scene is retried once).
        wall_s: Seconds the scene took (not part of the digest: it is wall clock).
        task: ``drive`` or ``walk`` (urban navigation: epdms and pdms are 0, ``details`` holds
            the walk's samples or outcome and ``subscores`` its headline numbers).
        details: The task's per-scene data beyond the driving columns (JSON).
    """

    config_hash: str
    scene_id: str
    scenario_type: str
    scenario_hash: str
    file_sha256: str
    checkpoint_sha256: str
    agent: str
    suite: str
    mode: str
    traffic: str
    protocol: str
    outcome: str
    error: str
    epdms: float
    pdms: float
    subscores: dict[str, float]
    stages: tuple[dict[str, Any], ...]
    recording: str
    attempts: int
    wall_s: float
    task: str = "drive"
    details: dict[str, Any] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SceneRow:
        """From ``dataclasses.asdict`` output (e.g. sent back by a worker)."""
        return cls(**{**data, "stages": tuple(data["stages"])})

    def digest(self) -> str:
        """sha256 of everything but the wall time (a driving row's as before the task existed)."""
        data = dataclasses.asdict(self)
        data.pop("wall_s")
        if self.task == "drive" and not self.details:
            del data["task"], data["details"]  # driving rows written before version 4 keep their digests
        data["stages"] = list(self.stages)
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()


class TamperedRowError(ValueError):
    """A stored row's content does not match its digest."""


class ResultStoreError(ValueError):
    """A run directory's results database that cannot be used: the message names the file and why."""


def _check_store_file(path: Path) -> None:
    """Refuse a results database that is a symbolic link or not a regular file (a missing one is made).

    A run directory's files are written in place: rows written through a link would land in
    another run's database, and a resumed run would skip scenes that this directory never ran.

    Raises:
        ResultStoreError: Naming the file, what was expected and what was found.
    """
    if path.is_symlink():
        raise ResultStoreError(
            f"{path}: expected the run's results database as a regular file, found a symbolic link to "
            f"{os.readlink(path)}; a run directory's files are written in place (copy the database instead)"
        )
    if path.exists() and not path.is_file():
        kind = "a directory" if path.is_dir() else "something that is not a regular file"
        raise ResultStoreError(f"{path}: expected the run's results database (a SQLite file), found {kind}")


def _unusable(path: Path, err: sqlite3.DatabaseError) -> ResultStoreError:
    """The error for a database SQLite refused: damaged or not SQLite at all, or one it cannot use now."""
    if isinstance(err, sqlite3.OperationalError):  # locked, read-only, I/O: the file may be fine
        return ResultStoreError(f"{path}: SQLite cannot use the run's results database ({err})")
    return ResultStoreError(
        f"{path}: expected the run's results database (SQLite), found a damaged file or one that is not "
        f"SQLite ({err}); move it away to start this run directory afresh"
    )


def _named(method):
    """Re-raise the SQLite errors of a :class:`ResultStore` method as :class:`ResultStoreError`, naming the file."""

    @functools.wraps(method)
    def wrapper(self: ResultStore, *args: Any, **kwargs: Any) -> Any:
        try:
            return method(self, *args, **kwargs)
        except sqlite3.DatabaseError as err:
            raise _unusable(self.path, err) from err

    return wrapper


class ResultStore:
    """Rows of one run directory.

    Args:
        run_dir: The run directory (created if missing).
        timeout_s: How long to wait for another writer's lock.

    Raises:
        ResultStoreError: The database is a symbolic link, not a regular file, damaged, not a
            SQLite file, of a schema this version does not read, or one SQLite cannot use (on
            opening it or on any later read or write), naming the file.
    """

    def __init__(self, run_dir: str | os.PathLike, timeout_s: float = 60.0) -> None:
        self.path = Path(run_dir) / DB_NAME
        _check_store_file(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
        except sqlite3.DatabaseError as err:
            raise _unusable(self.path, err) from err
        try:
            self._open()
        except BaseException:
            self._db.close()
            raise

    @_named
    def _open(self) -> None:
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL survives a killed process
        self._create()

    def _create(self) -> None:
        columns = ", ".join(
            f"{c} {'REAL' if c in ('epdms', 'pdms', 'wall_s') else 'INTEGER' if c == 'attempts' else 'TEXT'} NOT NULL"
            for c in _COLUMNS
        )
        self._db.execute(f"CREATE TABLE IF NOT EXISTS scenes ({columns}, PRIMARY KEY (config_hash, scene_id))")
        self._db.execute("CREATE TABLE IF NOT EXISTS runs (config_hash TEXT PRIMARY KEY, config TEXT NOT NULL)")
        self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        self._db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        found = self._db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0]
        if found == "3":
            self._migrate_from_3()
        elif found != str(SCHEMA_VERSION):
            raise ResultStoreError(
                f"{self.path}: results schema version {found}, this metis-eval reads {SCHEMA_VERSION}"
            )

    def _migrate_from_3(self) -> None:
        """A version-3 store (driving only) gains the task columns; its rows and digests stay valid."""
        with self._db:
            for column, default in _ADDED_IN_4.items():
                self._db.execute(f"ALTER TABLE scenes ADD COLUMN {column} TEXT NOT NULL DEFAULT {default}")
            self._db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))

    def close(self) -> None:
        """Close the connection."""
        self._db.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @_named
    def register(self, config_hash: str, config: dict[str, Any]) -> None:
        """Remember a run config (idempotent)."""
        self._db.execute("INSERT OR IGNORE INTO runs VALUES (?, ?)", (config_hash, json.dumps(config, sort_keys=True)))

    @_named
    def configs(self) -> dict[str, dict[str, Any]]:
        """Config hash -> config of every run in the store."""
        return {h: json.loads(c) for h, c in self._db.execute("SELECT config_hash, config FROM runs ORDER BY rowid")}

    @_named
    def put(self, row: SceneRow) -> bool:
        """Commit a row; False if the scene already has one (it is never counted twice)."""
        values = [_encode(getattr(row, c)) for c in _COLUMNS[:-1]] + [row.digest()]
        cursor = self._db.execute(
            f"INSERT OR IGNORE INTO scenes ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})", values
        )
        return cursor.rowcount == 1

    @_named
    def replace(self, row: SceneRow) -> None:
        """Commit a row over the scene's earlier one (a retried failure)."""
        values = [_encode(getattr(row, c)) for c in _COLUMNS[:-1]] + [row.digest()]
        self._db.execute(
            f"INSERT OR REPLACE INTO scenes ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})", values
        )

    @_named
    def finished(self, config_hash: str) -> set[str]:
        """Scene ids that already have a row."""
        rows = self._db.execute("SELECT scene_id FROM scenes WHERE config_hash = ?", (config_hash,))
        return {r[0] for r in rows}

    def epdms_by_scene(self, config_hash: str) -> dict[str, float]:
        """Scene id -> EPDMS of a run's rows (a scene that did not score counts 0, as in every headline)."""
        return {row.scene_id: row.epdms if row.outcome == "scored" else 0.0 for row in self.rows(config_hash)}

    @_named
    def rows(self, config_hash: str, *, check: bool = True) -> list[SceneRow]:
        """A run's rows in scene-id order.

        Raises:
            TamperedRowError: With ``check``, if a row's content does not match its digest.
        """
        cursor = self._db.execute(
            f"SELECT {', '.join(_COLUMNS)} FROM scenes WHERE config_hash = ? ORDER BY scene_id", (config_hash,)
        )
        out = []
        for values in cursor:
            data = dict(zip(_COLUMNS, values, strict=True))
            stored = data.pop("row_sha256")
            row = SceneRow(
                **{
                    **data,
                    "subscores": json.loads(data["subscores"]),
                    "stages": tuple(json.loads(data["stages"])),
                    "details": json.loads(data["details"]),
                }
            )
            if check and row.digest() != stored:
                raise TamperedRowError(
                    f"{self.path}: row {row.scene_id} (config {config_hash[:12]}) does not match its digest: "
                    "it was changed after it was written"
                )
            out.append(row)
        return out


def select_run(run: str, mode: str | None = None) -> tuple[Path, str, dict[str, Any]]:
    """The folder, config hash and config of the one run that ``run`` names; never creates a store.

    Args:
        run: A run directory or leaderboard entry folder, or ``DIR#HASH`` with a prefix of the
            run's config hash.
        mode: Narrows a folder that holds runs in both modes (``pseudo``, ``closed-loop``).

    Raises:
        FileNotFoundError: The folder holds no results database (opening one would create it).
        LookupError: Not exactly one run matches; the message lists the folder's runs.
    """
    directory, _, prefix = run.partition("#")
    if not (Path(directory) / DB_NAME).is_file():
        raise FileNotFoundError(f"{directory}: no {DB_NAME} (not a run directory or leaderboard entry folder)")
    with ResultStore(directory) as store:
        configs = store.configs()
    chosen = {h: c for h, c in configs.items() if h.startswith(prefix) and (mode is None or c["mode"] == mode)}
    if len(chosen) != 1:
        runs = ", ".join(f"{h[:12]} ({c['mode']}, {c.get('num_scenes') or 'all'} scenes)" for h, c in configs.items())
        raise LookupError(f"{run}: expected one run to match, found {len(chosen)} among: {runs}; add --mode or #HASH")
    config_hash, config = next(iter(chosen.items()))
    return Path(directory), config_hash, config


def scenes_to_rerun(rows: list[SceneRow], file_hashes: dict[str, str], retry_failed: bool = False) -> set[str]:
    """Which stored scenes a resumed run runs again.

    Args:
        rows: The run's stored rows.
        file_hashes: Scene id -> sha256 of its file now ('' if missing).
        retry_failed: Rerun every failed row (``agent_error`` too), not only the default ones.

    Returns:
        ``sim_error`` and ``timeout`` rows (the harness's failures, or a slow moment), ``data_error``
        rows whose scene file changed since (repaired), and with ``retry_failed`` every row that
        did not score.
    """
    out = set()
    for row in rows:
        if row.outcome == "scored":
            continue
        changed = row.outcome == "data_error" and file_hashes.get(row.scene_id, "") != row.file_sha256
        if retry_failed or row.outcome in RETRIED_BY_DEFAULT or changed:
            out.add(row.scene_id)
    return out


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes ('' if it cannot be read: the scene's load reports why)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def _encode(value: Any) -> Any:
    if isinstance(value, dict | tuple | list):
        return json.dumps(list(value) if isinstance(value, tuple) else value, sort_keys=True)
    return value
