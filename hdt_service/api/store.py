"""The API's durable store: SQLite in WAL mode, with a schema version and forward migrations.

Tables: ``tasks`` (one row per assigned task, its current state), ``task_events`` (every state
change and planner progress event of a task), ``safety_incidents`` (an alert above ``clear`` or a
protective stop, from its start to its end), ``recordings`` (an index of bus recordings by time
interval: data about files, never opened here) and ``adaptations`` (requests to adapt the policy
on a recorded interval).

Durability: every write is one transaction committed to the WAL before the method returns, so a write
the API acknowledged survives ``kill -9`` of the server (the bytes are in the operating system's
hands). ``synchronous="normal"`` (the default) leaves the fsync to the checkpoints: an operating system
crash or power cut may then lose the last commits, never the file's consistency. ``"full"`` fsyncs the
WAL at every commit and survives those too, at the price of the disk's fsync latency on every write
(measured in ``docs/benchmarks/api.md``). ``PRAGMA user_version`` holds the schema version;
:data:`MIGRATIONS` bring an older file up to date in order, each in its own transaction, and a
file from a newer hdt (a higher version) is refused with :class:`StoreError` rather than guessed at.

One write connection with group commit (writes that arrive during a commit go together into the
next one: one fsync for all of them), and one read connection per thread (WAL lets readers run
beside the writer, so a read never waits for a commit); methods are safe to call from any thread.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

MIGRATIONS: tuple[str, ...] = (
    # 1: tasks and their events
    """
    CREATE TABLE tasks (
        id TEXT PRIMARY KEY,
        kind TEXT NOT NULL,
        target TEXT NOT NULL,
        priority INTEGER NOT NULL,
        assignee TEXT NOT NULL,
        state TEXT NOT NULL,
        created_ns INTEGER NOT NULL,
        updated_ns INTEGER NOT NULL,
        started_ns INTEGER,
        finished_ns INTEGER,
        reason TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX tasks_created ON tasks (created_ns);
    CREATE INDEX tasks_state ON tasks (state);
    CREATE TABLE task_events (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        task_id TEXT NOT NULL REFERENCES tasks (id),
        t_ns INTEGER NOT NULL,
        event TEXT NOT NULL,
        state TEXT NOT NULL,
        detail TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX task_events_task ON task_events (task_id, id);
    """,
    # 2: safety incidents and the recording index
    """
    CREATE TABLE safety_incidents (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        t_start_ns INTEGER NOT NULL,
        t_end_ns INTEGER,
        alert TEXT NOT NULL,
        protective_stop INTEGER NOT NULL,
        min_d_rh REAL,
        reason TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX safety_incidents_start ON safety_incidents (t_start_ns);
    CREATE TABLE recordings (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        path TEXT NOT NULL,
        t_start_ns INTEGER NOT NULL,
        t_end_ns INTEGER NOT NULL,
        note TEXT NOT NULL DEFAULT ''
    );
    """,
    # 3: task progress and stage (from the planner), adaptation requests
    """
    ALTER TABLE tasks ADD COLUMN progress REAL NOT NULL DEFAULT 0.0;
    ALTER TABLE tasks ADD COLUMN stage TEXT NOT NULL DEFAULT '';
    CREATE TABLE adaptations (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        t_ns INTEGER NOT NULL,
        request TEXT NOT NULL,
        state TEXT NOT NULL,
        detail TEXT NOT NULL DEFAULT '',
        result TEXT
    );
    """,
)
"""Schema version ``n`` is reached by running ``MIGRATIONS[n - 1]`` on a file at version ``n - 1``."""

SCHEMA_VERSION = len(MIGRATIONS)
T = TypeVar("T")


class StoreError(RuntimeError):
    """The database cannot be used (a newer schema, not an SQLite file, unwritable); the message says which file."""


@dataclass(frozen=True)
class TaskRow:
    """One task as stored (times in epoch nanoseconds; ``target`` decoded from its JSON)."""

    id: str
    kind: str
    target: dict[str, Any]
    priority: int
    assignee: str
    state: str
    created_ns: int
    updated_ns: int
    started_ns: int | None
    finished_ns: int | None
    reason: str
    progress: float
    stage: str


@dataclass(frozen=True)
class EventRow:
    id: int
    task_id: str
    t_ns: int
    event: str
    state: str
    detail: str


@dataclass(frozen=True)
class IncidentRow:
    id: int
    t_start_ns: int
    t_end_ns: int | None
    alert: str
    protective_stop: bool
    min_d_rh: float | None
    reason: str


@dataclass(frozen=True)
class RecordingRow:
    id: int
    path: str
    t_start_ns: int
    t_end_ns: int
    note: str


@dataclass(frozen=True)
class AdaptationRow:
    id: int
    t_ns: int
    request: dict[str, Any]
    state: str
    detail: str
    result: dict[str, Any] | None


_TASK_COLUMNS = ("id, kind, target, priority, assignee, state, created_ns, updated_ns, started_ns, finished_ns, "
                 "reason, progress, stage")  # fmt: skip


_ORDERS = {"newest": "created_ns DESC, id", "oldest": "created_ns, id", "priority": "priority DESC, created_ns, id"}


def _task(row: Sequence[Any]) -> TaskRow:
    values = list(row)
    values[2] = json.loads(values[2])
    return TaskRow(*values)


Synchronous = Literal["normal", "full"]


class Store:
    """The SQLite file at ``path`` (created, with its folder, when missing), migrated to :data:`SCHEMA_VERSION`.

    ``synchronous``: ``normal`` (acknowledged writes survive the process being killed) or ``full`` (they
    survive a power cut too); see the module docstring.
    """

    def __init__(self, path: Path | str, synchronous: Synchronous = "normal") -> None:
        self.path = Path(path)
        if synchronous not in ("normal", "full"):
            raise ValueError(f"synchronous must be 'normal' or 'full', got {synchronous!r}")
        self.synchronous = synchronous
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10.0)
        except (OSError, sqlite3.Error) as e:
            raise StoreError(f"cannot open the task store {self.path}: {e}") from None
        self._lock = threading.Lock()
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._readers_lock = threading.Lock()
        self._pending: list[tuple[Callable[[sqlite3.Connection], Any], Future]] = []
        self._pending_lock = threading.Lock()
        self._committing = False
        try:
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
            self._db.execute("PRAGMA foreign_keys=ON")
            self.migrate()
        except sqlite3.DatabaseError as e:
            self._db.close()
            raise StoreError(f"{self.path} is not a usable SQLite database: {e}") from None
        except StoreError:
            self._db.close()
            raise
        if mode.lower() != "wal":
            raise StoreError(f"{self.path}: SQLite refused WAL mode (journal_mode={mode})")

    # schema ---------------------------------------------------------------
    @property
    def version(self) -> int:
        with self._lock:
            return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    def migrate(self) -> int:
        """Run the migrations this file lacks; return the version it had. A newer file is a :class:`StoreError`."""
        with self._lock:
            have = int(self._db.execute("PRAGMA user_version").fetchone()[0])
            if have > SCHEMA_VERSION:
                raise StoreError(f"{self.path} has schema version {have}, newer than this hdt's {SCHEMA_VERSION}: "
                                 "use a newer hdt or another --db")  # fmt: skip
            for version in range(have + 1, SCHEMA_VERSION + 1):
                statements = [x.strip() for x in MIGRATIONS[version - 1].split(";") if x.strip()]
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    for sql in statements:
                        self._db.execute(sql)
                    self._db.execute(f"PRAGMA user_version = {version}")
                    self._db.execute("COMMIT")
                except BaseException:
                    self._db.execute("ROLLBACK")
                    raise
            return have

    def _write(self, work: Callable[[sqlite3.Connection], T]) -> T:
        """Run ``work(db)`` in a write transaction; return its result once the transaction is committed.

        Group commit: writes that arrive while a commit is under way are committed together in the next
        transaction (each in its own savepoint, so one failing write leaves the others), one fsync for
        all of them under ``synchronous=full``. The first waiting caller commits the batch; the others
        wait for it.
        """
        done: Future[T] = Future()
        with self._pending_lock:
            self._pending.append((work, done))
            lead, self._committing = not self._committing, True
        if lead:
            self._commit_batches()
        return done.result()

    def _commit_batches(self) -> None:
        while True:
            with self._pending_lock:
                batch, self._pending = self._pending, []
                if not batch:
                    self._committing = False
                    return
            outcomes: list[tuple[Future, Any, BaseException | None]] = []
            with self._lock:
                try:
                    self._db.execute("BEGIN IMMEDIATE")
                    for work, done in batch:
                        self._db.execute("SAVEPOINT w")
                        try:
                            outcomes.append((done, work(self._db), None))
                        except Exception as e:
                            self._db.execute("ROLLBACK TO w")
                            outcomes.append((done, None, e))
                        self._db.execute("RELEASE w")
                    self._db.execute("COMMIT")
                except BaseException as e:  # the transaction itself failed: nothing of it was written
                    if self._db.in_transaction:
                        self._db.execute("ROLLBACK")
                    outcomes = [(done, None, e) for _, done in batch]
            for done, result, error in outcomes:
                if error is None:
                    done.set_result(result)
                else:
                    done.set_exception(error)

    def _read(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        """A query on this thread's read connection (opened on first use, read-only)."""
        db = getattr(self._local, "db", None)
        if db is None:
            db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, check_same_thread=False, timeout=10.0)
            self._local.db = db
            with self._readers_lock:
                self._readers.append(db)
        return db.execute(sql, params).fetchall()

    def writable(self) -> bool:
        """True when a write transaction can be taken now (``/readyz``)."""
        try:
            self._write(lambda db: db.execute("SELECT 1"))
        except sqlite3.Error:
            return False
        return True

    # tasks ----------------------------------------------------------------
    def create_task(self, row: TaskRow, event: str = "assigned", detail: str = "") -> TaskRow:
        """Insert a new task and its first event in one transaction."""

        def work(db: sqlite3.Connection) -> TaskRow:
            db.execute(f"INSERT INTO tasks ({_TASK_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                       (row.id, row.kind, json.dumps(row.target), row.priority, row.assignee, row.state,
                        row.created_ns, row.updated_ns, row.started_ns, row.finished_ns, row.reason, row.progress,
                        row.stage))  # fmt: skip
            db.execute("INSERT INTO task_events (task_id, t_ns, event, state, detail) VALUES (?, ?, ?, ?, ?)",
                       (row.id, row.created_ns, event, row.state, detail))  # fmt: skip
            return row

        return self._write(work)

    def update_task(self, task_id: str, *, event: str, detail: str = "", t_ns: int | None = None,
                    **changes: Any) -> TaskRow | None:  # fmt: skip
        """Change the task's columns (``state``, ``progress``, ``stage``, ...) and log ``event``, in one transaction."""
        t_ns = time.time_ns() if t_ns is None else t_ns
        allowed = {"state", "started_ns", "finished_ns", "reason", "progress", "stage"}
        if set(changes) - allowed:
            raise ValueError(f"cannot change {sorted(set(changes) - allowed)} of a task")

        def work(db: sqlite3.Connection) -> TaskRow | None:
            cur = db.execute("SELECT state FROM tasks WHERE id = ?", (task_id,)).fetchone()
            if cur is None:
                return None
            sets = ", ".join(f"{k} = ?" for k in changes)
            db.execute(f"UPDATE tasks SET updated_ns = ?{', ' if sets else ''}{sets} WHERE id = ?",
                       (t_ns, *changes.values(), task_id))  # fmt: skip
            db.execute("INSERT INTO task_events (task_id, t_ns, event, state, detail) VALUES (?, ?, ?, ?, ?)",
                       (task_id, t_ns, event, changes.get("state", cur[0]), detail))  # fmt: skip
            return _task(db.execute(f"SELECT {_TASK_COLUMNS} FROM tasks WHERE id = ?", (task_id,)).fetchone())

        return self._write(work)

    def task(self, task_id: str) -> TaskRow | None:
        rows = self._read(f"SELECT {_TASK_COLUMNS} FROM tasks WHERE id = ?", (task_id,))
        return _task(rows[0]) if rows else None

    def tasks(self, *, states: Sequence[str] = (), kind: str | None = None, assignee: str | None = None,
              since_ns: int | None = None, until_ns: int | None = None, limit: int = 100, offset: int = 0,
              order: str = "newest") -> list[TaskRow]:  # fmt: skip
        """Tasks filtered by state, kind, assignee and creation time ``[since_ns, until_ns)``.

        ``order``: ``newest`` first (the default), ``oldest`` first, or ``priority`` (highest, then oldest).
        """
        where, params = _interval("created_ns", since_ns, until_ns)
        if states:
            where.append(f"state IN ({', '.join('?' * len(states))})")
            params += list(states)
        for col, value in (("kind", kind), ("assignee", assignee)):
            if value is not None:
                where.append(f"{col} = ?")
                params.append(value)
        sql = f"SELECT {_TASK_COLUMNS} FROM tasks{_where(where)} ORDER BY {_ORDERS[order]} LIMIT ? OFFSET ?"
        return [_task(r) for r in self._read(sql, (*params, limit, offset))]

    def count_by_state(self) -> dict[str, int]:
        return {state: int(n) for state, n in self._read("SELECT state, COUNT(*) FROM tasks GROUP BY state")}

    def events(self, task_id: str) -> list[EventRow]:
        rows = self._read("SELECT id, task_id, t_ns, event, state, detail FROM task_events WHERE task_id = ? "
                          "ORDER BY id", (task_id,))  # fmt: skip
        return [EventRow(*r) for r in rows]

    # safety ---------------------------------------------------------------
    def open_incident(self, t_ns: int, alert: str, protective_stop: bool, d_rh: float | None, reason: str) -> int:
        return self._write(lambda db: int(db.execute(
            "INSERT INTO safety_incidents (t_start_ns, alert, protective_stop, min_d_rh, reason) "
            "VALUES (?, ?, ?, ?, ?)",
            (t_ns, alert, int(protective_stop), d_rh, reason)).lastrowid))  # fmt: skip

    def update_incident(self, incident_id: int, *, alert: str, protective_stop: bool, d_rh: float | None,
                        t_end_ns: int | None = None) -> None:  # fmt: skip
        """Raise the incident's worst level and stop flag, lower its min distance; close it with ``t_end_ns``."""
        order = "CASE alert WHEN 'stop' THEN 3 WHEN 'slow' THEN 2 WHEN 'warning' THEN 1 ELSE 0 END"
        new = {"stop": 3, "slow": 2, "warning": 1}.get(alert, 0)
        self._write(lambda db: db.execute(
            f"UPDATE safety_incidents SET alert = CASE WHEN {order} < ? THEN ? ELSE alert END, "
            "protective_stop = MAX(protective_stop, ?), "
            "min_d_rh = CASE WHEN ? IS NULL THEN min_d_rh WHEN min_d_rh IS NULL THEN ? "
            "ELSE MIN(min_d_rh, ?) END, t_end_ns = COALESCE(?, t_end_ns) WHERE id = ?",
            (new, alert, int(protective_stop), d_rh, d_rh, d_rh, t_end_ns, incident_id)))  # fmt: skip

    def incidents(self, *, since_ns: int | None = None, until_ns: int | None = None, limit: int = 100
                  ) -> list[IncidentRow]:  # fmt: skip
        """Incidents newest first, started in ``[since_ns, until_ns)``."""
        sql = "SELECT id, t_start_ns, t_end_ns, alert, protective_stop, min_d_rh, reason FROM safety_incidents"
        where, params = _interval("t_start_ns", since_ns, until_ns)
        rows = self._read(sql + _where(where) + " ORDER BY t_start_ns DESC, id DESC LIMIT ?", (*params, limit))
        return [IncidentRow(r[0], r[1], r[2], r[3], bool(r[4]), r[5], r[6]) for r in rows]

    def close_open_incidents(self, t_ns: int) -> None:
        """Close incidents a previous run left open (it stopped without seeing them end)."""
        self._write(lambda db: db.execute("UPDATE safety_incidents SET t_end_ns = ? WHERE t_end_ns IS NULL", (t_ns,)))

    # recordings -----------------------------------------------------------
    def add_recording(self, path: str, t_start_ns: int, t_end_ns: int, note: str = "") -> RecordingRow:
        ident = self._write(lambda db: int(db.execute(
            "INSERT INTO recordings (path, t_start_ns, t_end_ns, note) VALUES (?, ?, ?, ?)",
            (path, t_start_ns, t_end_ns, note)).lastrowid))  # fmt: skip
        return RecordingRow(ident, path, t_start_ns, t_end_ns, note)

    def recordings(self, *, since_ns: int | None = None, until_ns: int | None = None, limit: int = 100
                   ) -> list[RecordingRow]:  # fmt: skip
        where, params = _interval("t_start_ns", since_ns, until_ns)
        rows = self._read("SELECT id, path, t_start_ns, t_end_ns, note FROM recordings" + _where(where) +
                          " ORDER BY t_start_ns DESC, id DESC LIMIT ?", (*params, limit))  # fmt: skip
        return [RecordingRow(*r) for r in rows]

    # adaptations ----------------------------------------------------------
    def add_adaptation(self, request: dict[str, Any], state: str, detail: str) -> AdaptationRow:
        t_ns = time.time_ns()
        ident = self._write(lambda db: int(db.execute(
            "INSERT INTO adaptations (t_ns, request, state, detail) VALUES (?, ?, ?, ?)",
            (t_ns, json.dumps(request), state, detail)).lastrowid))  # fmt: skip
        return AdaptationRow(ident, t_ns, request, state, detail, None)

    def update_adaptation(self, ident: int, state: str, detail: str, result: dict[str, Any] | None = None) -> None:
        self._write(lambda db: db.execute("UPDATE adaptations SET state = ?, detail = ?, result = ? WHERE id = ?",
                                          (state, detail, None if result is None else json.dumps(result), ident)))

    def adaptations(self, limit: int = 100) -> list[AdaptationRow]:
        rows = self._read("SELECT id, t_ns, request, state, detail, result FROM adaptations ORDER BY id DESC "
                          "LIMIT ?", (limit,))  # fmt: skip
        return [_adaptation(r) for r in rows]

    def adaptation(self, ident: int) -> AdaptationRow | None:
        rows = self._read("SELECT id, t_ns, request, state, detail, result FROM adaptations WHERE id = ?", (ident,))
        return _adaptation(rows[0]) if rows else None

    def close(self) -> None:
        with self._readers_lock:
            for db in self._readers:
                db.close()
            self._readers.clear()
        with self._lock:
            self._db.close()


def _adaptation(r: Sequence[Any]) -> AdaptationRow:
    return AdaptationRow(r[0], r[1], json.loads(r[2]), r[3], r[4], None if r[5] is None else json.loads(r[5]))


def _interval(column: str, since_ns: int | None, until_ns: int | None) -> tuple[list[str], list[Any]]:
    """SQL conditions and parameters for ``since_ns <= column < until_ns`` (either bound optional)."""
    where: list[str] = []
    params: list[Any] = []
    if since_ns is not None:
        where.append(f"{column} >= ?")
        params.append(since_ns)
    if until_ns is not None:
        where.append(f"{column} < ?")
        params.append(until_ns)
    return where, params


def _where(conditions: list[str]) -> str:
    return " WHERE " + " AND ".join(conditions) if conditions else ""
