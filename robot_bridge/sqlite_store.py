"""Opening the project's SQLite files one way: WAL (readers never block the writer, a crashed
process leaves every committed row), incremental auto-vacuum, autocommit, shared across
threads behind the caller's lock, the parent folder created; and checkpointing and pruning
them off the writers' path (:class:`Checkpointer`)."""

from __future__ import annotations

import os
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path


def create_private(path: str | Path) -> Path:
    """Make ``path``'s folder (0700 where it is new) and the file itself owner-only (0600) if
    it does not exist yet. Audit rows name operators, command records hold every command:
    other local users have no business reading them. SQLite gives the ``-wal`` and ``-shm``
    files it makes beside a database the database file's own mode."""
    p = Path(path)
    p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    if not p.exists():
        os.close(os.open(p, os.O_CREAT | os.O_RDWR, 0o600))
    return p


def open_sqlite(
    path: str | Path, synchronous: str = "FULL", timeout_s: float = 10.0
) -> sqlite3.Connection:
    """A connection to ``path`` in WAL mode with ``synchronous`` ("FULL": every commit is
    fsynced; "NORMAL": it survives a process crash and reaches the disk with the next sync)."""
    if synchronous not in ("FULL", "NORMAL"):
        raise ValueError(f"synchronous: found {synchronous!r}, expected 'FULL' or 'NORMAL'")
    p = create_private(path)
    db = sqlite3.connect(str(p), check_same_thread=False, timeout=timeout_s, isolation_level=None)
    incremental_vacuum_mode(db)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute(f"PRAGMA synchronous={synchronous}")
    return db


def incremental_vacuum_mode(db: sqlite3.Connection) -> None:
    """Let pruned pages go back to the file system (``PRAGMA incremental_vacuum`` after a
    prune). SQLite takes the mode only before a file's first table: a file made before this
    keeps ``auto_vacuum=NONE`` (its free pages are reused, never returned) until a one-time
    ``VACUUM`` (docs/robot-cell.md, Records)."""
    db.execute("PRAGMA auto_vacuum=INCREMENTAL")


def give_back_free_pages(db: sqlite3.Connection) -> None:
    """Return the free pages of an incremental-vacuum file to the file system (a no-op on a
    file without it)."""
    db.execute("PRAGMA incremental_vacuum").fetchall()


class Checkpointer:
    """Checkpoints the WAL of one SQLite file in a thread of its own, never in a commit.

    SQLite's automatic checkpoint runs inside the commit that takes the WAL past 1000 pages:
    6-9 ms on our disk, in the middle of whatever that commit was for (a command row before its
    query goes out, a controller's claim before it acts); on the bridge benchmark those few
    commits were its p99. Here the writer's connection ``db`` has it off and calls
    :meth:`committed` after each commit; this thread runs a passive checkpoint on its own
    connection (it never blocks the writer, and SQLite releases the GIL meanwhile) once no
    commit came for ``idle_s`` (a cell is idle between commands most of the time), or after
    ``max_commits`` commits under sustained load. The second keeps the WAL small and reused in
    place, which keeps each commit's fsync cheap (a WAL that keeps growing needs a journal
    commit of the file system on every fsync); 300 measured better than 100 (checkpoints
    competing with commits for the disk) and than 5000 (a growing WAL). Durability is
    unchanged: a committed row is in the WAL, synced as its writer chose, before and after.

    ``maintain(stop)``, when given, runs in this thread too: once soon after the start and then
    every ``maintain_every_s``, between checkpoints (the owner's pruning; it should return soon
    after ``stop`` is set). Its errors are dropped: a prune that fails is retried next time,
    and must never stop the checkpoints.

    A passive checkpoint never shrinks the WAL, and under sustained load the writer seldom
    finds it wholly checkpointed with no reader on it, which is when SQLite starts it over:
    the soak benchmark (bench/soak.py) saw the audit's WAL grow 1.5x in 2,000 picks and go on
    growing. So once the WAL file is over ``wal_limit_bytes`` after a checkpoint, the thread
    runs a TRUNCATE checkpoint: it waits for the readers, holds new writers back for those
    few milliseconds, and leaves the WAL empty. It happens once per that many bytes written,
    never per commit.
    """

    def __init__(
        self,
        path: str | Path,
        db: sqlite3.Connection,
        idle_s: float = 0.1,
        max_commits: int = 300,
        maintain: Callable[[threading.Event], object] | None = None,
        maintain_every_s: float = 3600.0,
        wal_limit_bytes: int = 8 * 2**20,
    ) -> None:
        db.execute("PRAGMA wal_autocheckpoint=0")
        self.wal_path = Path(f"{path}-wal")
        self.wal_limit_bytes = wal_limit_bytes
        self.idle_s = idle_s
        self.max_commits = max_commits
        self.maintain = maintain
        self.maintain_every_s = maintain_every_s
        self._next_maintenance = time.monotonic() + min(1.0, maintain_every_s)
        self._conn = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._commits = 0  # since the last checkpoint
        self._count_lock = threading.Lock()
        self._dirty = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"checkpoint {Path(path).name}", daemon=True
        )
        self._thread.start()

    def committed(self) -> None:
        """One more commit. Wakes the thread only on the first after a checkpoint: nothing on
        the path of every commit."""
        with self._count_lock:
            self._commits += 1
            first = self._commits == 1
        if first:
            self._dirty.set()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if not self._dirty.wait(self._maintain_due()):
                    self._run_maintenance()
                    continue
                while not self._stop.is_set():
                    seen = self._commits
                    self._stop.wait(self.idle_s)
                    if self._commits == seen or self._commits >= self.max_commits:
                        break
                if self._stop.is_set():
                    return
                with self._count_lock:
                    self._commits = 0
                    self._dirty.clear()
                try:
                    self._conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
                    if self._wal_size() > self.wal_limit_bytes:
                        self._conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()
                except sqlite3.Error:  # busy (another process checkpoints): the next one will
                    pass
                if self._maintain_due() == 0.0:
                    self._run_maintenance()
        finally:
            self._conn.close()

    def _wal_size(self) -> int:
        try:
            return self.wal_path.stat().st_size
        except OSError:  # no WAL yet
            return 0

    def _maintain_due(self) -> float | None:
        """Seconds until the next maintenance (0 when due), None without one."""
        if self.maintain is None:
            return None
        return max(0.0, self._next_maintenance - time.monotonic())

    def _run_maintenance(self) -> None:
        if self.maintain is None or self._stop.is_set():
            return
        try:
            self.maintain(self._stop)
        except Exception:  # retried next time; the checkpoints go on either way
            pass
        self._next_maintenance = time.monotonic() + self.maintain_every_s

    def close(self) -> None:
        """Stop the thread (idempotent); the last connection to close checkpoints the rest."""
        self._stop.set()
        self._dirty.set()
        self._thread.join(timeout=5.0)


def undeclare_all(handles: list[object]) -> None:
    """Undeclare Zenoh entities (subscribers, queryables, tokens) that may already be gone."""
    for h in handles:
        try:
            h.undeclare()  # type: ignore[attr-defined]
        except Exception:
            pass
