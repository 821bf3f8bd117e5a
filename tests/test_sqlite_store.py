"""The WAL checkpointer: rows reach the database file off the writers' path."""

from __future__ import annotations

import shutil
import sqlite3
import stat
import time
from pathlib import Path

from robot_bridge.sqlite_store import Checkpointer, open_sqlite


def _rows_in_main_file(path: Path, tmp: Path) -> int:
    """Rows in the database file alone (its WAL left behind): what checkpoints moved there."""
    copy = tmp / "copy.db"
    shutil.copyfile(path, copy)
    with sqlite3.connect(copy) as db:
        return int(db.execute("SELECT count(*) FROM t").fetchone()[0])


def _writer(path: Path) -> sqlite3.Connection:
    db = open_sqlite(path, "FULL")
    db.execute("CREATE TABLE t (v INTEGER)")
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # the table is in the file from the start
    return db


def test_an_idle_file_is_checkpointed(tmp_path: Path) -> None:
    path = tmp_path / "a.db"
    db = _writer(path)
    ck = Checkpointer(path, db, idle_s=0.02, max_commits=10**6)
    for i in range(5):
        db.execute("INSERT INTO t VALUES (?)", (i,))
        ck.committed()
    deadline = time.monotonic() + 5.0
    while _rows_in_main_file(path, tmp_path) < 5 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert _rows_in_main_file(path, tmp_path) == 5
    ck.close()
    db.close()


def test_sustained_load_is_checkpointed_every_max_commits(tmp_path: Path) -> None:
    path = tmp_path / "b.db"
    db = _writer(path)
    ck = Checkpointer(path, db, idle_s=0.2, max_commits=20)
    for i in range(200):  # never idle for 0.2 s
        db.execute("INSERT INTO t VALUES (?)", (i,))
        ck.committed()
        time.sleep(0.005)
    assert _rows_in_main_file(path, tmp_path) >= 20
    ck.close()
    db.close()


def test_a_wal_over_its_limit_is_emptied(tmp_path: Path) -> None:
    """A passive checkpoint leaves the WAL file at its largest; over the limit, the next
    checkpoint truncates it (bench/soak.py saw it grow without bound otherwise)."""
    path = tmp_path / "w.db"
    db = _writer(path)
    ck = Checkpointer(path, db, idle_s=0.1, max_commits=10**6, wal_limit_bytes=256 * 2**10)
    wal = Path(f"{path}-wal")
    for i in range(300):  # about 1.2 MB of pages, faster than the idle checkpoint
        db.execute("INSERT INTO t VALUES (?)", (i,))
        db.execute("INSERT INTO t VALUES (zeroblob(4000))")
        ck.committed()
    grown = wal.stat().st_size
    assert grown > 4 * ck.wal_limit_bytes
    end = time.monotonic() + 10
    while wal.stat().st_size > ck.wal_limit_bytes and time.monotonic() < end:
        time.sleep(0.05)
    assert wal.stat().st_size <= ck.wal_limit_bytes, (grown, wal.stat().st_size)
    assert _rows_in_main_file(path, tmp_path) == 600  # nothing lost on the way
    ck.close()
    db.close()


def test_no_checkpoint_runs_inside_a_commit(tmp_path: Path) -> None:
    path = tmp_path / "c.db"
    db = _writer(path)
    ck = Checkpointer(path, db, idle_s=60.0, max_commits=10**6)
    for i in range(2000):  # past SQLite's automatic checkpoint at 1000 pages
        db.execute("INSERT INTO t VALUES (?)", (i,))
        ck.committed()
    assert _rows_in_main_file(path, tmp_path) == 0
    ck.close()
    db.close()


def test_records_are_owner_only(tmp_path: Path) -> None:
    """The audit (operator names) and the controllers' records (every command) are 0600 in a
    0700 folder, their WAL and shared-memory files too."""
    from robot_bridge.audit import AuditLog
    from robot_bridge.controllers.command_record import CommandRecord

    audit = AuditLog(tmp_path / "new" / "audit.db")
    audit.append("state", {"what": "test"})
    record = CommandRecord(tmp_path / "new" / "arm.db")
    try:
        assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o700
        files = sorted((tmp_path / "new").iterdir())
        assert {f.name for f in files} >= {"audit.db", "audit.db-wal", "arm.db"}
        for f in files:
            assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    finally:
        audit.close()
        record.close()


def test_maintenance_runs_in_the_checkpoint_thread_soon_after_the_start(tmp_path: Path) -> None:
    import threading

    path = tmp_path / "a.db"
    db = _writer(path)
    ran = threading.Event()
    ckpt = Checkpointer(path, db, maintain=lambda stop: ran.set(), maintain_every_s=3600.0)
    try:
        assert ran.wait(10.0)
    finally:
        ckpt.close()
        db.close()
