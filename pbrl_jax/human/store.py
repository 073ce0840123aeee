"""The label store of human-feedback runs: one SQLite database (WAL mode, ``synchronous=FULL``)
shared by the trainer and the labelling server, each through its own connections.

Tables:

- ``runs(id, created, out_dir, config)`` — one row per human run (``config``: JSON);
- ``sessions(run_id, session, created, status, num_queries, closed, margin)`` — a feedback
  session's queries are published as one transaction with it; ``status`` is ``open`` while labels
  may still change, ``closed`` once the trainer has fed them into the reward fit; ``margin``: the
  session's scale of a segment return (``feedback.Queries.margin``, B-Pref's skip/equal thresholds);
- ``queries(id, run_id, session, position, seg_left, seg_right, video_left, video_right, meta,
  created, key_left, key_right, horizon, dim, x, gt)`` — one query pair (``position`` in the
  session, the two segments' indices in the learner's segment pool, their videos, ``meta``: JSON
  segment metadata) and what a replay and the teacher-agreement table need (``segment_record``):
  each segment's identity key (``segment_key``: SHA-256 of its H × d float32 step features),
  the pair's step features ``x`` (obs ⊕ action, float32 ``[2, H, d]``, little-endian bytes) and
  its ground-truth per-step rewards ``gt`` (float32 ``[2, H]``) — kept for analysis, never served;
- ``labels(id, query_id, value, labeller, created, response_s, undone)`` — every answer ever
  given (an undone one keeps its row with ``undone`` set); at most one live (``undone IS NULL``)
  label per query, enforced by a partial unique index.

Every write is one transaction committed before the method returns, so a label the server has
acknowledged is on disk: a killed trainer or server loses none. A second label for an answered
query changes nothing: the same value is acknowledged again (idempotent retry), a different one is
refused (``LabelConflict``). A write the disk refuses (full, read-only, an I/O error) raises
``engine.run_io.RunIOError`` — one line: the store, its path, the OS's or SQLite's reason — after
rolling back its transaction, so every label committed before is kept and the store takes the next
write as before (``Store.failed``).

Schema versions (``PRAGMA user_version``): 0 — the first, without ``sessions.margin`` and the
``queries`` columns from ``key_left`` on; 1 — with them. Opening a version-0 database adds the
columns (empty for the queries already there: ``recorded`` gives them no arrays, and
the replay teacher and the agreement table refuse a run none of whose queries has it).
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import threading
import time
from typing import Any

import numpy as np

from pbrl_jax.engine import run_io

VALUES = ("left", "right", "equal", "skip")  # skip: "can't tell" (counts against the budget)
# P(σ¹ ≻ σ⁰) of each answer: the left video shows segment 0, the right one segment 1.
SOFT_LABEL = {"left": 0.0, "right": 1.0, "equal": 0.5}

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
  id TEXT PRIMARY KEY, created REAL NOT NULL, out_dir TEXT, config TEXT);
CREATE TABLE IF NOT EXISTS sessions (
  run_id TEXT NOT NULL REFERENCES runs(id), session INTEGER NOT NULL, created REAL NOT NULL,
  status TEXT NOT NULL CHECK (status IN ('open', 'closed')), num_queries INTEGER NOT NULL,
  closed REAL, margin REAL, PRIMARY KEY (run_id, session));
CREATE TABLE IF NOT EXISTS queries (
  id INTEGER PRIMARY KEY AUTOINCREMENT, run_id TEXT NOT NULL, session INTEGER NOT NULL,
  position INTEGER NOT NULL, seg_left INTEGER NOT NULL, seg_right INTEGER NOT NULL,
  video_left TEXT, video_right TEXT, meta TEXT, created REAL NOT NULL,
  key_left TEXT, key_right TEXT, horizon INTEGER, dim INTEGER, x BLOB, gt BLOB,
  UNIQUE (run_id, session, position),
  FOREIGN KEY (run_id, session) REFERENCES sessions(run_id, session));
CREATE TABLE IF NOT EXISTS labels (
  id INTEGER PRIMARY KEY AUTOINCREMENT, query_id INTEGER NOT NULL REFERENCES queries(id),
  value TEXT NOT NULL CHECK (value IN ('left', 'right', 'equal', 'skip')), labeller TEXT,
  created REAL NOT NULL, response_s REAL, undone REAL);
CREATE UNIQUE INDEX IF NOT EXISTS one_live_label ON labels(query_id) WHERE undone IS NULL;
"""
SCHEMA_VERSION = 1
# Columns version 1 added: (table, column, type). Version-0 databases get them on opening.
ADDED_IN_1 = (("sessions", "margin", "REAL"), ("queries", "key_left", "TEXT"),
              ("queries", "key_right", "TEXT"),
              ("queries", "horizon", "INTEGER"), ("queries", "dim", "INTEGER"), ("queries", "x", "BLOB"),
              ("queries", "gt", "BLOB"))
# SQLite's result codes (primary, ``sqlite_errorcode & 0xff``) of a write the disk refused
IO_CODES = {"SQLITE_PERM": 3, "SQLITE_READONLY": 8, "SQLITE_IOERR": 10, "SQLITE_FULL": 13,
            "SQLITE_CANTOPEN": 14}
KEPT = "every label acknowledged before it (committed; this write was rolled back)"
RECORD_FIELDS = ("key_left", "key_right", "horizon", "dim", "x", "gt")  # queries' columns from segment_record


def segment_key(x: np.ndarray) -> str:
    """The identity key of one segment: SHA-256 (hex) of its step features ``[H, d]`` as
    little-endian float32 bytes — equal keys mean bit-identical segments."""
    return hashlib.sha256(np.ascontiguousarray(x, dtype="<f4").tobytes()).hexdigest()


def segment_record(x: np.ndarray, gt: np.ndarray) -> dict[str, Any]:
    """The columns a query stores for replay and agreement, from its pair's step features ``x``
    ``[2, H, d]`` (the teacher's H core steps) and ground-truth per-step rewards ``gt`` ``[2, H]``."""
    x, gt = np.asarray(x, "<f4"), np.asarray(gt, "<f4")
    if x.ndim != 3 or x.shape[0] != 2 or gt.shape != x.shape[:2]:
        raise ValueError(f"a query's segments are x [2, H, d] and gt [2, H], got {x.shape} and {gt.shape}")
    return {"key_left": segment_key(x[0]), "key_right": segment_key(x[1]), "horizon": int(x.shape[1]),
            "dim": int(x.shape[2]), "x": x.tobytes(), "gt": gt.tobytes()}


class StoreError(ValueError):
    """A request the store refuses (unknown query, bad value, closed session); nothing changed."""


class LabelConflict(StoreError):
    """A second, different label for an answered query."""


class Store:
    """The database at ``path`` (created with its schema if missing). Thread-safe: each thread
    gets its own connection. ``timeout_s``: how long a write waits for another writer's lock."""

    def __init__(self, path: str, timeout_s: float = 30.0):
        self.path, self.timeout_s = os.path.abspath(path), timeout_s
        self._local = threading.local()
        db = self._db()
        try:
            db.executescript(SCHEMA)  # idempotent (IF NOT EXISTS); commits itself
        except sqlite3.OperationalError as e:
            failed = self.failed(e, "open")
            if failed is None:
                raise
            raise failed from e
        self._migrate()

    # --- connections ---------------------------------------------------------------------
    def _db(self) -> sqlite3.Connection:
        db = getattr(self._local, "db", None)
        if db is None:
            try:
                os.makedirs(os.path.dirname(self.path), exist_ok=True)
                db = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
                db.row_factory = sqlite3.Row
                mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if mode.lower() != "wal":
                    raise RuntimeError(f"{self.path}: SQLite refused WAL mode ({mode})")
                db.execute("PRAGMA synchronous=FULL")  # a commit is on disk before it returns
                db.execute("PRAGMA foreign_keys=ON")
            except (sqlite3.OperationalError, OSError) as e:
                if db is not None:
                    db.close()
                failed = self.failed(e, "open")
                if failed is None:
                    raise
                raise failed from e
            self._local.db = db
        return db

    def failed(self, e: BaseException, doing: str = "write") -> run_io.RunIOError | None:
        """``e`` as the store's ``RunIOError`` if it is the disk refusing a write (an ``OSError``,
        or SQLite's full / read-only / I/O error / cannot-open result: SQLite's words), else None.
        ``doing``: "write" (a transaction, rolled back) or "open"."""
        if isinstance(e, sqlite3.OperationalError):
            name = getattr(e, "sqlite_errorname", None)
            if name is None or (e.sqlite_errorcode & 0xFF) not in IO_CODES.values():
                return None
            found = run_io.io_reason(e)
            reason, code = f"{e} [{name}]", found[1] if found else None
        else:
            found = run_io.io_reason(e)
            if found is None:
                return None
            reason, code = found
        kept = KEPT if doing == "write" else "the store as it was (nothing was written)"
        return run_io.RunIOError("the label store", self.path, reason, code=code, kept=kept)

    class _Tx:
        """One write transaction: committed on success, rolled back on any failure (also a failed
        COMMIT: SQLite may leave the transaction open, or may have rolled it back itself); a
        failure the disk caused is raised as ``RunIOError``."""

        def __init__(self, store):
            self.store, self.db = store, store._db()

        def __enter__(self):
            try:
                self.db.execute("BEGIN IMMEDIATE")  # take the write lock now: no upgrade deadlocks
            except sqlite3.OperationalError as e:
                self._end(e)
                raise
            return self.db

        def __exit__(self, exc_type, exc, tb):
            if exc_type is None:
                try:
                    self.db.execute("COMMIT")
                    return False
                except sqlite3.Error as e:
                    self._end(e)
                    raise
            self._end(exc)
            return False

        def _end(self, e: BaseException) -> None:
            """Roll back what is left of the transaction; raise ``e`` as ``RunIOError`` if the
            disk caused it (else return: the caller lets ``e`` pass as it was)."""
            if self.db.in_transaction:
                try:
                    self.db.execute("ROLLBACK")
                except sqlite3.Error:  # the connection is unusable: the next call opens another
                    self.db.close()
                    self.store._local.db = None
            failed = self.store.failed(e) if isinstance(e, (sqlite3.OperationalError, OSError)) else None
            if failed is not None:
                raise failed from e

    def _tx(self):
        return Store._Tx(self)

    def _migrate(self) -> None:
        """Bring a database of an older schema version to ``SCHEMA_VERSION`` (one transaction)."""
        with self._tx() as db:
            if db.execute("PRAGMA user_version").fetchone()[0] >= SCHEMA_VERSION:
                return
            for table, column, kind in ADDED_IN_1:
                have = {r["name"] for r in db.execute(f"PRAGMA table_info({table})")}
                if column not in have:
                    db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {kind}")
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def close(self) -> None:
        db = getattr(self._local, "db", None)
        if db is not None:
            db.close()
            self._local.db = None

    # --- runs and sessions (the trainer) ---------------------------------------------------
    def ensure_run(self, run_id: str, out_dir: str = "", config: dict | None = None) -> None:
        """Register run ``run_id`` (kept as it is if it exists: a resumed run)."""
        with self._tx() as db:
            db.execute("INSERT OR IGNORE INTO runs (id, created, out_dir, config) VALUES (?, ?, ?, ?)",
                       (run_id, time.time(), out_dir, json.dumps(config or {})))

    def publish_session(self, run_id: str, session: int, queries: list[dict[str, Any]],
                        margin: float | None = None) -> list[int]:
        """Publish session ``session``'s queries (one transaction): each a dict with ``seg_left``,
        ``seg_right``, ``video_left``, ``video_right``, optional ``meta`` (JSON-able) and optional
        ``segment_record`` columns; ``margin``: the session's return scale. Returns
        their ids in order. Publishing a session that exists returns its ids unchanged if its
        queries are the same pairs (a resumed trainer re-selecting them), else raises."""
        with self._tx() as db:
            old = db.execute("SELECT id, seg_left, seg_right FROM queries WHERE run_id = ? AND session = ? "
                             "ORDER BY position", (run_id, session)).fetchall()
            if old or db.execute("SELECT 1 FROM sessions WHERE run_id = ? AND session = ?",
                                 (run_id, session)).fetchone():
                pairs = [(q["seg_left"], q["seg_right"]) for q in queries]
                if [(r["seg_left"], r["seg_right"]) for r in old] != pairs:
                    raise StoreError(f"run {run_id!r} session {session} was published with other "
                                     "queries (the resumed learner selected different pairs)")
                return [r["id"] for r in old]
            now = time.time()
            db.execute("INSERT INTO sessions (run_id, session, created, status, num_queries, margin) "
                       "VALUES (?, ?, ?, 'open', ?, ?)",
                       (run_id, session, now, len(queries), None if margin is None else float(margin)))
            ids = []
            for pos, q in enumerate(queries):
                cur = db.execute(
                    "INSERT INTO queries (run_id, session, position, seg_left, seg_right, video_left, "
                    "video_right, meta, created, " + ", ".join(RECORD_FIELDS) + ") "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?" + ", ?" * len(RECORD_FIELDS) + ")",
                    (run_id, session, pos, int(q["seg_left"]), int(q["seg_right"]), q.get("video_left"),
                     q.get("video_right"), json.dumps(q.get("meta", {})), now,
                     *(q.get(f) for f in RECORD_FIELDS)))
                ids.append(cur.lastrowid)
            return ids

    def close_session(self, run_id: str, session: int) -> None:
        """Mark a session consumed by the reward fit: its labels can no longer be given or undone."""
        with self._tx() as db:
            db.execute("UPDATE sessions SET status = 'closed', closed = ? WHERE run_id = ? AND session = ? "
                       "AND status = 'open'", (time.time(), run_id, session))

    def session(self, run_id: str, session: int) -> dict | None:
        row = self._db().execute("SELECT * FROM sessions WHERE run_id = ? AND session = ?",
                                 (run_id, session)).fetchone()
        return dict(row) if row else None

    def open_session(self, run_id: str) -> int | None:
        """The newest open session of the run (None: nothing to label now)."""
        row = self._db().execute("SELECT MAX(session) FROM sessions WHERE run_id = ? AND status = 'open'",
                                 (run_id,)).fetchone()
        return row[0]

    def runs(self) -> list[str]:
        return [r[0] for r in self._db().execute("SELECT id FROM runs ORDER BY created")]

    # --- queries and labels ----------------------------------------------------------------
    def queries(self, run_id: str, session: int) -> list[dict]:
        """The session's queries in order, each with its live label (``value``, ``labeller``,
        ``response_s``, ``labelled_at``; None when unanswered)."""
        rows = self._db().execute(
            "SELECT q.*, l.value, l.labeller, l.response_s, l.created AS labelled_at, l.id AS label_id "
            "FROM queries q LEFT JOIN labels l ON l.query_id = q.id AND l.undone IS NULL "
            "WHERE q.run_id = ? AND q.session = ? ORDER BY q.position", (run_id, session)).fetchall()
        return [_query_dict(r) for r in rows]

    def query(self, query_id: int) -> dict | None:
        row = self._db().execute(
            "SELECT q.*, l.value, l.labeller, l.response_s, l.created AS labelled_at, l.id AS label_id "
            "FROM queries q LEFT JOIN labels l ON l.query_id = q.id AND l.undone IS NULL WHERE q.id = ?",
            (query_id,)).fetchone()
        return _query_dict(row) if row else None

    def add_label(self, query_id: int, value: str, labeller: str = "", response_s: float | None = None
                  ) -> tuple[dict, bool]:
        """Record the answer ``value`` (one of ``VALUES``) to query ``query_id``, committed before
        it returns. Returns (the live label, whether it is new). The same value again returns the
        existing label (``False``); another value raises ``LabelConflict``; an unknown query, a bad
        value or a closed session raise ``StoreError``. Nothing changes unless a label is new."""
        if value not in VALUES:
            raise StoreError(f"label must be one of {VALUES}, got {value!r}")
        if response_s is not None and not (isinstance(response_s, (int, float)) and response_s >= 0):
            raise StoreError(f"response_s must be a number ≥ 0, got {response_s!r}")
        with self._tx() as db:
            q = db.execute("SELECT q.id, s.status FROM queries q JOIN sessions s ON s.run_id = q.run_id "
                           "AND s.session = q.session WHERE q.id = ?", (query_id,)).fetchone()
            if q is None:
                raise StoreError(f"unknown query id {query_id!r}")
            live = db.execute("SELECT * FROM labels WHERE query_id = ? AND undone IS NULL",
                              (query_id,)).fetchone()
            if live is not None:
                if live["value"] == value:
                    return dict(live), False
                raise LabelConflict(f"query {query_id} is already answered {live['value']!r}; "
                                    "undo it first to change it")
            if q["status"] != "open":
                raise StoreError(f"query {query_id}'s session is closed (its labels were used)")
            cur = db.execute("INSERT INTO labels (query_id, value, labeller, created, response_s) "
                             "VALUES (?, ?, ?, ?, ?)",
                             (query_id, value, labeller, time.time(), response_s))
            row = db.execute("SELECT * FROM labels WHERE id = ?", (cur.lastrowid,)).fetchone()
            return dict(row), True

    def undo_last(self, run_id: str, session: int, labeller: str | None = None) -> dict | None:
        """Undo the newest live label of an open session (of ``labeller``, if given): it stays in
        the table with ``undone`` set. Returns it (None: nothing to undo). Raises ``StoreError``
        for a closed or unknown session."""
        with self._tx() as db:
            s = db.execute("SELECT status FROM sessions WHERE run_id = ? AND session = ?",
                           (run_id, session)).fetchone()
            if s is None:
                raise StoreError(f"unknown session {session} of run {run_id!r}")
            if s["status"] != "open":
                raise StoreError(f"session {session} is closed (its labels were used): nothing to undo")
            sql = ("SELECT l.* FROM labels l JOIN queries q ON q.id = l.query_id WHERE q.run_id = ? "
                   "AND q.session = ? AND l.undone IS NULL")
            args = [run_id, session]
            if labeller is not None:
                sql += " AND l.labeller = ?"
                args.append(labeller)
            row = db.execute(sql + " ORDER BY l.id DESC LIMIT 1", args).fetchone()
            if row is None:
                return None
            db.execute("UPDATE labels SET undone = ? WHERE id = ?", (time.time(), row["id"]))
            return dict(row)

    def labels(self, run_id: str | None = None, live_only: bool = True) -> list[dict]:
        """Every label (of ``run_id``), oldest first, with its query's session and position."""
        sql = ("SELECT l.*, q.run_id, q.session, q.position FROM labels l "
               "JOIN queries q ON q.id = l.query_id")
        where, args = [], []
        if run_id is not None:
            where.append("q.run_id = ?")
            args.append(run_id)
        if live_only:
            where.append("l.undone IS NULL")
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [dict(r) for r in self._db().execute(sql + " ORDER BY l.id", args)]


    def recorded(self, run_id: str) -> list[dict]:
        """Every query of run ``run_id`` in (session, position) order, for a replay and the
        agreement table: ``id``, ``session``, ``position``, ``value`` (its live label; None:
        unanswered), ``margin`` (its session's), ``key_left``/``key_right``, ``x`` ``[2, H, d]``
        and ``gt`` ``[2, H]`` float32 arrays (None for a query stored without them: schema 0)."""
        rows = self._db().execute(
            "SELECT q.id, q.session, q.position, q.key_left, q.key_right, q.horizon, q.dim, q.x, q.gt, "
            "s.margin, l.value FROM queries q "
            "JOIN sessions s ON s.run_id = q.run_id AND s.session = q.session "
            "LEFT JOIN labels l ON l.query_id = q.id AND l.undone IS NULL WHERE q.run_id = ? "
            "ORDER BY q.session, q.position", (run_id,)).fetchall()
        out = []
        for r in rows:
            d = dict(r)
            h, dim = d.pop("horizon"), d.pop("dim")
            has = d["x"] is not None and d["gt"] is not None
            d["x"] = np.frombuffer(d["x"], "<f4").reshape(2, h, dim) if has else None
            d["gt"] = np.frombuffer(d["gt"], "<f4").reshape(2, h) if has else None
            out.append(d)
        return out


def _query_dict(row) -> dict:
    d = {k: row[k] for k in row.keys() if k not in ("x", "gt")}  # the arrays: ``recorded``
    d["meta"] = json.loads(d["meta"] or "{}")
    return d
