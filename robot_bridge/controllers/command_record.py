"""The controllers' durable record of executed command ids, so that no id runs twice.

One SQLite file per controller key (WAL): a row per command id, written as ``running``
*before* the command executes and updated with its ack when it finishes. A repeat of an id is
answered from that row, also after a restart; a row still ``running`` from an earlier run of
the controller means the command was interrupted (the process died mid-command), and it is
answered as such rather than executed again.

The record is bounded by a time window, as replay caches are: a command is taken only when its
``ts`` is within ``window_s`` of this controller's clock (:class:`StaleCommandError` otherwise,
answered ``rejected``), and a finished row is pruned once both its command's ``ts`` and its
claim are more than ``window_s`` old. A repeat that could still be taken therefore always
finds its row; one that would not find it is outside the window and refused. A ``running``
row is never pruned.

Durability costs one fsync per command: the claim is committed with ``synchronous=FULL``
(it must be on disk before anything moves), the ack with ``synchronous=NORMAL`` (it reaches
disk with the next claim; losing it in a power cut only turns a later repeat's answer from
"done" into "interrupted, not executed again", never into a second execution).
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections import OrderedDict
from pathlib import Path

from robot_bridge.errors import BridgeError, MessageError
from robot_bridge.protocol.messages import Ack, decode
from robot_bridge.sqlite_store import (
    Checkpointer,
    create_private,
    give_back_free_pages,
    incremental_vacuum_mode,
)
from robot_bridge.state_dir import default_state_dir

# cmd_ts: the command's own ts (NULL in rows written before the window).
SCHEMA = """
CREATE TABLE IF NOT EXISTS commands (
    id TEXT PRIMARY KEY,
    state TEXT NOT NULL CHECK (state IN ('running', 'done')),
    ack TEXT,
    claimed_ts REAL NOT NULL,
    done_ts REAL,
    cmd_ts REAL
) WITHOUT ROWID;
"""

#: Seconds a command's ``ts`` may be from the controller's clock (and a record is kept).
DEFAULT_WINDOW_S = 86400.0
#: Rows deleted per transaction when pruning: a claim waits for one batch at most.
PRUNE_BATCH = 500


class RecordClosedError(BridgeError):
    """The command record was used after :meth:`CommandRecord.close`."""


class StaleCommandError(MessageError):
    """A command's ``ts`` is outside the record's window: it is refused, never executed."""


def record_path_for(key: str) -> Path:
    """Where the controller serving Zenoh key ``key`` keeps its record:
    ``<state dir>/controllers/<key, '/' as '_'>.db``, e.g. ``multicup_cell1_arm_cmd.db``."""
    return default_state_dir() / "controllers" / (key.replace("/", "_") + ".db")


def interrupted_ack(cid: str) -> Ack:
    """The answer to a repeat of a command that an earlier run of the controller began and
    never finished."""
    return Ack(
        cid,
        False,
        "failed",
        f"command {cid!r} was interrupted by a controller restart; not executed again",
        duplicate=True,
    )


class CommandRecord:
    """Executed command ids and their acks in one SQLite file; thread-safe.

    Several records (in one process or several) may open the same file: each has its own
    connection, and SQLite serialises their writes (``timeout_s`` waits for the lock).
    ``cache_size`` finished acks are kept in memory in front of the file; the file is the
    truth, so an id evicted from the cache is still found. ``window_s``: see the module
    docstring; the record prunes itself soon after the start and then every
    ``prune_every_s`` (by default ``window_s / 4``, at most an hour) in its checkpoint thread;
    0: only when :meth:`prune` is called.
    """

    def __init__(
        self,
        path: str | Path,
        cache_size: int = 10000,
        timeout_s: float = 10.0,
        window_s: float = DEFAULT_WINDOW_S,
        prune_every_s: float | None = None,
    ) -> None:
        if not window_s > 0:
            raise ValueError(f"command record window_s: found {window_s!r}, expected > 0")
        self.path = create_private(path)
        self.cache_size = cache_size
        self.window_s = window_s
        self._cache: OrderedDict[str, Ack] = OrderedDict()
        self._mine: set[str] = set()  # claimed by this record and not finished yet
        self._lock = threading.Lock()
        self._db: sqlite3.Connection | None = sqlite3.connect(
            str(self.path), check_same_thread=False, timeout=timeout_s, isolation_level=None
        )
        incremental_vacuum_mode(self._db)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.executescript(SCHEMA)
        columns = {r[1] for r in self._db.execute("PRAGMA table_info(commands)")}
        if "cmd_ts" not in columns:  # a record from before the window
            try:
                self._db.execute("ALTER TABLE commands ADD COLUMN cmd_ts REAL")
            except sqlite3.OperationalError:  # another process added it meanwhile
                pass
        self._checkpointer = Checkpointer(
            self.path,
            self._db,
            maintain=(lambda stop: self.prune(stop=stop)) if prune_every_s != 0 else None,
            maintain_every_s=prune_every_s or min(3600.0, window_s / 4),
        )

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            raise RecordClosedError(f"command record {str(self.path)!r}: closed")
        return self._db

    def check_window(self, ts: float, now: float | None = None) -> None:
        """Raise :class:`StaleCommandError` when a command's ``ts`` is more than ``window_s``
        from ``now`` (this controller's clock), in the past or the future."""
        now = time.time() if now is None else now
        if abs(now - ts) > self.window_s:
            raise StaleCommandError(
                f"command ts {ts:.3f} is {now - ts:+.0f} s from the controller's clock, "
                f"outside the {self.window_s:g} s window; not executed (a replay, or the "
                "clocks of bridge and controller disagree)"
            )

    def claim(self, cid: str, ts: float | None = None) -> bool:
        """Record ``cid`` as running, on disk, before it executes. True when it was new (the
        caller executes it now); False when the id is already recorded (answer it with
        :meth:`get`, never execute it). ``ts``: the command's own time, checked against the
        window first (:meth:`check_window`); None takes the claim's time."""
        now = time.time()
        if ts is not None:
            self.check_window(ts, now)
        with self._lock:
            if cid in self._cache or cid in self._mine:
                return False
            db = self._conn()
            db.execute("PRAGMA synchronous=FULL")
            cur = db.execute(
                "INSERT INTO commands (id, state, claimed_ts, cmd_ts) VALUES (?, 'running', ?, ?)"
                " ON CONFLICT (id) DO NOTHING",
                (cid, now, now if ts is None else ts),
            )
            self._checkpointer.committed()
            if cur.rowcount != 1:
                return False
            self._mine.add(cid)
            return True

    def in_flight(self, cid: str) -> bool:
        """Whether ``cid`` was claimed by this record and has no ack yet."""
        with self._lock:
            return cid in self._mine

    def get(self, cid: str) -> Ack | None:
        """The recorded ack of command ``cid``; for a command an earlier run of the controller
        began and never finished, :func:`interrupted_ack`; None when the id is unknown or
        still running here."""
        with self._lock:
            ack = self._cache.get(cid)
            if ack is not None:
                self._cache.move_to_end(cid)
                return ack
            if cid in self._mine:
                return None
            row = (
                self._conn()
                .execute("SELECT state, ack FROM commands WHERE id = ?", (cid,))
                .fetchone()
            )
        if row is None:
            return None
        state, text = row
        if state == "running" or text is None:
            return interrupted_ack(cid)
        try:
            ack = decode(text, Ack)
        except MessageError:  # a damaged row still means: executed, do not run it again
            ack = Ack(
                cid,
                False,
                "failed",
                f"command {cid!r} was executed; its record is unreadable; not executed again",
                duplicate=True,
            )
        self._remember(cid, ack)
        return ack

    def put(self, cid: str, ack: Ack) -> None:
        """Record the ack of command ``cid`` (claimed or not: a claim is implied)."""
        with self._lock:
            db = self._conn()
            db.execute("PRAGMA synchronous=NORMAL")
            now = time.time()
            db.execute(
                "INSERT INTO commands (id, state, ack, claimed_ts, done_ts)"
                " VALUES (?, 'done', ?, ?, ?)"
                " ON CONFLICT (id) DO UPDATE SET state = 'done', ack = excluded.ack,"
                " done_ts = excluded.done_ts",
                (cid, ack.to_json(), now, now),
            )
            self._checkpointer.committed()
            self._mine.discard(cid)
        self._remember(cid, ack)

    def _remember(self, cid: str, ack: Ack) -> None:
        with self._lock:
            self._cache[cid] = ack
            self._cache.move_to_end(cid)
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)

    def prune(self, now: float | None = None, stop: threading.Event | None = None) -> int:
        """Delete the finished rows whose command ``ts`` and claim are both older than the
        window; returns how many. Found on a connection of its own (a reader never blocks the
        writer), deleted by id in small batches; a ``running`` row is never deleted."""
        cutoff = (time.time() if now is None else now) - self.window_s
        reader = sqlite3.connect(str(self.path), timeout=10.0)
        try:
            ids = [
                r[0]
                for r in reader.execute(
                    "SELECT id FROM commands WHERE state = 'done' AND claimed_ts < ? "
                    "AND coalesce(cmd_ts, claimed_ts) < ?",
                    (cutoff, cutoff),
                )
            ]
        finally:
            reader.close()
        gone = 0
        for k in range(0, len(ids), PRUNE_BATCH):
            if stop is not None and stop.is_set():
                break
            batch = ids[k : k + PRUNE_BATCH]
            with self._lock:
                db = self._conn()
                db.execute("BEGIN IMMEDIATE")
                try:
                    db.executemany(
                        "DELETE FROM commands WHERE id = ? AND state = 'done'",
                        [(i,) for i in batch],
                    )
                    db.execute("COMMIT")
                except BaseException:
                    db.execute("ROLLBACK")
                    raise
                for i in batch:
                    self._cache.pop(i, None)
            gone += len(batch)
        if gone:
            with self._lock:
                give_back_free_pages(self._conn())
        return gone

    def __len__(self) -> int:
        """Number of recorded command ids (running or done)."""
        with self._lock:
            return int(self._conn().execute("SELECT count(*) FROM commands").fetchone()[0])

    def close(self) -> None:
        """Close the file (idempotent). The acks recorded so far are on disk."""
        self._checkpointer.close()
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None
