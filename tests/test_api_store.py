"""The task store: WAL, schema version and migrations, refusals, filters, incidents."""

from __future__ import annotations

import sqlite3

import pytest

from hdt_service.api.store import MIGRATIONS, SCHEMA_VERSION, Store, StoreError, TaskRow


def _row(i: int, **kw) -> TaskRow:
    base = dict(id=f"t{i}", kind="pick_place", target={}, priority=0, assignee="robot", state="queued",
                created_ns=1000 + i, updated_ns=1000 + i, started_ns=None, finished_ns=None, reason="", progress=0.0,
                stage="")  # fmt: skip
    return TaskRow(**{**base, **kw})


def test_a_new_store_is_wal_at_the_latest_version(tmp_path) -> None:
    store = Store(tmp_path / "sub" / "a.db")
    assert store.version == SCHEMA_VERSION
    db = sqlite3.connect(tmp_path / "sub" / "a.db")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    store.close()


def test_an_old_file_is_migrated_and_keeps_its_rows(tmp_path) -> None:
    path = tmp_path / "old.db"
    db = sqlite3.connect(path)
    db.executescript(MIGRATIONS[0])
    db.execute("INSERT INTO tasks (id, kind, target, priority, assignee, state, created_ns, updated_ns) "
               "VALUES ('t1', 'drawer_open', '{}', 2, 'robot', 'queued', 5, 5)")  # fmt: skip
    db.execute("PRAGMA user_version = 1")
    db.commit()
    db.close()
    store = Store(path)
    assert store.version == SCHEMA_VERSION
    row = store.task("t1")
    assert (row.kind, row.priority, row.progress, row.stage) == ("drawer_open", 2, 0.0, "")
    store.close()


def test_a_file_from_a_newer_hdt_is_refused(tmp_path) -> None:
    path = tmp_path / "new.db"
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(StoreError, match=f"schema version {SCHEMA_VERSION + 1}, newer"):
        Store(path)


def test_a_file_that_is_not_sqlite_is_refused_naming_it(tmp_path) -> None:
    path = tmp_path / "notes.db"
    path.write_bytes(b"just some text, not a database" * 100)
    with pytest.raises(StoreError, match=r"notes\.db"):
        Store(path)


def test_tasks_filter_and_page_newest_first(tmp_path) -> None:
    store = Store(tmp_path / "f.db")
    for i in range(5):
        store.create_task(_row(i, kind="hand_over" if i % 2 else "pick_place", assignee="human" if i == 3 else "robot"))
    assert [r.id for r in store.tasks()] == ["t4", "t3", "t2", "t1", "t0"]
    assert [r.id for r in store.tasks(kind="hand_over")] == ["t3", "t1"]
    assert [r.id for r in store.tasks(assignee="human")] == ["t3"]
    assert [r.id for r in store.tasks(since_ns=1002, until_ns=1004)] == ["t3", "t2"]
    assert [r.id for r in store.tasks(limit=2, offset=1)] == ["t3", "t2"]
    store.update_task("t0", event="cancelled", state="cancelled")
    assert [r.id for r in store.tasks(states=("cancelled",))] == ["t0"]
    assert store.count_by_state() == {"queued": 4, "cancelled": 1}
    store.close()


def test_an_incident_keeps_its_worst_level_and_closest_distance(tmp_path) -> None:
    store = Store(tmp_path / "i.db")
    ident = store.open_incident(10, "warning", False, 0.6, "close")
    store.update_incident(ident, alert="stop", protective_stop=True, d_rh=0.2)
    store.update_incident(ident, alert="slow", protective_stop=False, d_rh=0.4, t_end_ns=30)
    (inc,) = store.incidents()
    assert (inc.alert, inc.protective_stop, inc.min_d_rh, inc.t_end_ns) == ("stop", True, 0.2, 30)
    store.open_incident(40, "slow", False, None, "")
    store.close_open_incidents(50)
    assert all(i.t_end_ns is not None for i in store.incidents())
    store.close()


def test_concurrent_writes_are_committed_together_and_a_failing_one_leaves_the_others(tmp_path) -> None:
    import threading

    store = Store(tmp_path / "g.db", "full")
    errors: list[Exception] = []

    def write(i: int) -> None:
        try:
            store.create_task(_row(i % 40))  # ids repeat: every second insert of an id fails (primary key)
        except sqlite3.IntegrityError as e:
            errors.append(e)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(80)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(store.tasks(limit=1000)) == 40 and len(errors) == 40
    assert all(len(store.events(f"t{i}")) == 1 for i in range(40))  # a failed insert left no event behind
    store.close()
