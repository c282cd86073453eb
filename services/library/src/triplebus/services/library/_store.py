"""SQLite persistence of the library: demonstrations, APIs, and the log of versions.

One file holds everything. Every change (seeding, append, delete, reset) is one transaction
that writes the new rows, one `versions` row and one `changes` row per item added or deleted
(deleted items keep their full JSON there, so history can be audited or undone by hand).
Embeddings are cached next to each demonstration with the embedder's name, so a restart with
the same model re-encodes nothing.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import numpy.typing as npt
from triplebus.schemas import ApiDef, Demonstration
from triplebus.services.library._errors import StoreError

__all__ = ["SCHEMA", "Change", "LibraryStore", "StoredDemo"]

SCHEMA = 1
"""Layout version of the SQLite file (bumped only with a migration)."""

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS demos (
    id TEXT PRIMARY KEY,
    task TEXT NOT NULL,
    thought TEXT NOT NULL,
    code TEXT NOT NULL,
    apis TEXT NOT NULL,             -- JSON list of API names
    source TEXT NOT NULL,
    embedding BLOB,                 -- float32, little endian, unit length
    embedder TEXT,                  -- name of the embedder that produced `embedding`
    added_version INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS apis (
    name TEXT PRIMARY KEY,
    signature TEXT NOT NULL,
    doc TEXT NOT NULL,
    source TEXT NOT NULL,
    builtin INTEGER NOT NULL,
    added_version INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS versions (
    version INTEGER PRIMARY KEY,
    created_ns INTEGER NOT NULL,
    reason TEXT NOT NULL,
    added TEXT NOT NULL,            -- JSON list of "demo:<id>" / "api:<name>"
    deleted TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS changes (
    version INTEGER NOT NULL REFERENCES versions(version),
    op TEXT NOT NULL CHECK (op IN ('add', 'delete')),
    kind TEXT NOT NULL CHECK (kind IN ('demo', 'api')),
    key TEXT NOT NULL,
    payload TEXT NOT NULL           -- the item as JSON
);
"""

Vector = npt.NDArray[np.float32]


@dataclass(frozen=True)
class Change:
    """One library version: what it added and deleted (`demo:<id>` / `api:<name>` keys)."""

    version: int
    added: list[str]
    deleted: list[str]
    reason: str
    created_ns: int = 0


@dataclass(frozen=True)
class StoredDemo:
    """A demonstration as stored, with its cached embedding (None if absent or stale)."""

    demo: Demonstration
    embedding: Vector | None


def _demo_key(demo_id: str) -> str:
    return f"demo:{demo_id}"


def _api_key(name: str) -> str:
    return f"api:{name}"


class LibraryStore:
    """The SQLite file of one library.

    Args:
        path: the database file (its folder is created), or None for a private in-memory
            database (benchmarks, tests).

    Raises:
        StoreError: the file is not a triplebus library of a known schema, or cannot be opened.
    """

    def __init__(self, path: Path | None) -> None:
        self.path = path
        try:
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
            # The node may call the handler from more than one thread; `_lock` serialises use.
            self._db = sqlite3.connect(
                ":memory:" if path is None else str(path),
                check_same_thread=False,
                isolation_level=None,
                timeout=10.0,
            )
            if path is not None:
                self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(_DDL)
            row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if row is None:
                self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA),))
            elif row[0] != str(SCHEMA):
                raise StoreError(
                    f"{path} has library schema {row[0]}, this build reads schema {SCHEMA}; "
                    "open it with a matching triplebus version or start a new data directory"
                )
        except sqlite3.Error as exc:
            raise StoreError(
                f"cannot open the library database {path}: {exc}; check the path and that no "
                "other process holds it locked"
            ) from exc
        self._lock = threading.RLock()

    def close(self) -> None:
        """Close the database (idempotent)."""
        with self._lock:
            self._db.close()

    # --- reads ---------------------------------------------------------------------------

    @property
    def version(self) -> int:
        """The newest version number (0 for an empty file)."""
        with self._lock:
            row = self._db.execute("SELECT COALESCE(MAX(version), 0) FROM versions").fetchone()
        return int(row[0])

    def demos(self, embedder: str, dim: int) -> list[StoredDemo]:
        """Every demonstration in insertion order, with embeddings cached under `embedder`."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id, task, thought, code, apis, source, embedding, embedder "
                "FROM demos ORDER BY rowid"
            ).fetchall()
        out = []
        for did, task, thought, code, apis, source, blob, emb_name in rows:
            demo = Demonstration(
                id=did, task=task, thought=thought, code=code, apis=json.loads(apis), source=source
            )
            vec: Vector | None = None
            if blob is not None and emb_name == embedder and len(blob) == 4 * dim:
                vec = np.frombuffer(blob, dtype="<f4").astype(np.float32)
            out.append(StoredDemo(demo, vec))
        return out

    def apis(self) -> list[ApiDef]:
        """Every API: built-ins first, then learned ones in the order they were added."""
        with self._lock:
            rows = self._db.execute(
                "SELECT name, signature, doc, source, builtin FROM apis "
                "ORDER BY builtin DESC, added_version, rowid"
            ).fetchall()
        return [
            ApiDef(name=n, signature=s, doc=d, source=src, builtin=bool(b))
            for n, s, d, src, b in rows
        ]

    def history(self, limit: int | None = None) -> list[Change]:
        """Versions, newest first."""
        sql = (
            "SELECT version, added, deleted, reason, created_ns FROM versions ORDER BY version DESC"
        )
        with self._lock:
            rows = self._db.execute(sql + (f" LIMIT {int(limit)}" if limit else "")).fetchall()
        return [Change(v, json.loads(a), json.loads(d), r, ns) for v, a, d, r, ns in rows]

    def changes(self, version: int) -> list[tuple[str, str, str, str]]:
        """(op, kind, key, payload JSON) of each item one version added or deleted."""
        with self._lock:
            return self._db.execute(
                "SELECT op, kind, key, payload FROM changes WHERE version=? ORDER BY rowid",
                (version,),
            ).fetchall()

    # --- writes --------------------------------------------------------------------------

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    yield self._db
                except BaseException:
                    self._db.execute("ROLLBACK")
                    raise
                self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                raise StoreError(f"library database write failed: {exc}") from exc

    def commit(
        self,
        reason: str,
        *,
        add_apis: Sequence[ApiDef] = (),
        add_demos: Sequence[tuple[Demonstration, Vector, str]] = (),
        delete_demos: Sequence[str] = (),
        delete_all: bool = False,
    ) -> Change:
        """Write one new version atomically.

        Args:
            reason: why (seed, append, delete, reset), kept in the log.
            add_apis: APIs to insert.
            add_demos: (demonstration, embedding, embedder name) to insert.
            delete_demos: ids of demonstrations to delete (deleted before the inserts).
            delete_all: delete every demonstration and learned API first (a reset).

        Returns:
            The new version's record.
        """
        now = time.time_ns()
        with self._tx() as db:
            version = (
                int(db.execute("SELECT COALESCE(MAX(version), 0) FROM versions").fetchone()[0]) + 1
            )
            added: list[str] = []
            deleted: list[str] = []
            log: list[tuple[str, str, str, str]] = []
            if delete_all:
                delete_demos = [r[0] for r in db.execute("SELECT id FROM demos ORDER BY rowid")]
                for (name,) in db.execute("SELECT name FROM apis WHERE builtin=0 ORDER BY rowid"):
                    payload = self._api_json(db, name)
                    db.execute("DELETE FROM apis WHERE name=?", (name,))
                    deleted.append(_api_key(name))
                    log.append(("delete", "api", name, payload))
            for did in delete_demos:
                payload = self._demo_json(db, did)
                db.execute("DELETE FROM demos WHERE id=?", (did,))
                deleted.append(_demo_key(did))
                log.append(("delete", "demo", did, payload))
            for api in add_apis:
                db.execute(
                    "INSERT OR REPLACE INTO apis VALUES (?, ?, ?, ?, ?, ?)",
                    (api.name, api.signature, api.doc, api.source, int(api.builtin), version),
                )
                added.append(_api_key(api.name))
                log.append(("add", "api", api.name, msgspec.json.encode(api).decode()))
            for demo, vec, emb_name in add_demos:
                db.execute(
                    "INSERT INTO demos VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        demo.id, demo.task, demo.thought, demo.code, json.dumps(demo.apis),
                        demo.source, np.asarray(vec, dtype="<f4").tobytes(), emb_name, version,
                    ),
                )  # fmt: skip
                added.append(_demo_key(demo.id))
                log.append(("add", "demo", demo.id, msgspec.json.encode(demo).decode()))
            db.execute(
                "INSERT INTO versions VALUES (?, ?, ?, ?, ?)",
                (version, now, reason, json.dumps(added), json.dumps(deleted)),
            )
            db.executemany(
                "INSERT INTO changes VALUES (?, ?, ?, ?, ?)", [(version, *row) for row in log]
            )
        return Change(version, added, deleted, reason, now)

    def cache_embeddings(self, rows: Sequence[tuple[str, Vector]], embedder: str) -> None:
        """Store fresh embeddings of existing demonstrations (a cache fill, not a version)."""
        with self._tx() as db:
            db.executemany(
                "UPDATE demos SET embedding=?, embedder=? WHERE id=?",
                [(np.asarray(v, dtype="<f4").tobytes(), embedder, did) for did, v in rows],
            )

    @staticmethod
    def _demo_json(db: sqlite3.Connection, did: str) -> str:
        row = db.execute(
            "SELECT id, task, thought, code, apis, source FROM demos WHERE id=?", (did,)
        ).fetchone()
        if row is None:
            return "{}"
        demo = Demonstration(
            id=row[0], task=row[1], thought=row[2], code=row[3], apis=json.loads(row[4]),
            source=row[5],
        )  # fmt: skip
        return msgspec.json.encode(demo).decode()

    @staticmethod
    def _api_json(db: sqlite3.Connection, name: str) -> str:
        row = db.execute(
            "SELECT name, signature, doc, source, builtin FROM apis WHERE name=?", (name,)
        ).fetchone()
        api = ApiDef(name=row[0], signature=row[1], doc=row[2], source=row[3], builtin=bool(row[4]))
        return msgspec.json.encode(api).decode()
