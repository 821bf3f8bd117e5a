"""The audit log: every plan, approval, command, acknowledgement and fault, appended durably.

SQLite in WAL mode. A row appended with ``sync=True`` (the default) is committed with
synchronous=FULL: the WAL is fsynced, so it and every row before it are on disk when ``append``
returns. A row appended with ``sync=False`` is committed without the fsync: it survives a crash
of any process at once (it is in the file) and reaches the disk with the next synced row. The
bridge uses that as a write-ahead queue: acknowledgements and step rows are not synced on their
own, but every command row is, before the command goes out, so nothing moves before everything
that led to it is on disk (one fsync per command instead of three). Several processes may
append at once.

Nothing that runs per start, per pick or per frame reads the whole log: ``kind`` is indexed,
the cycles still open are a table of their own (a row inserted with a cycle's start row and
deleted with its end row, in the same transaction), the rows per kind are counted as they are
appended (:meth:`AuditLog.count`), and the newest rows are read from the end
(:meth:`AuditLog.tail`, :meth:`AuditLog.last_seq`). Rows older than ``keep_days`` are moved,
off the writers' path, to one archive file per day beside the log (``audit-YYYY-MM-DD.db``, the
same table), which :func:`read_events` and ``multicup audit --archives`` read.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot_bridge.sqlite_store import (
    Checkpointer,
    create_private,
    give_back_free_pages,
    open_sqlite,
)

SCHEMA = """
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    ts REAL NOT NULL,
    kind TEXT NOT NULL,
    plan_id TEXT,
    command_id TEXT,
    session TEXT,
    payload TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_command ON events(command_id);
CREATE INDEX IF NOT EXISTS events_plan ON events(plan_id);
CREATE INDEX IF NOT EXISTS events_kind ON events(kind);
"""

# Made by :meth:`AuditLog._migrate`, filled once from the rows when a log predates them.
OPEN_CYCLES = """
CREATE TABLE open_cycles (
    cycle_id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    plan_id TEXT
) WITHOUT ROWID;
"""
COUNTS = "CREATE TABLE counts (kind TEXT PRIMARY KEY, n INTEGER NOT NULL) WITHOUT ROWID;"

# An archive file: the same rows and indexes, seq kept (no AUTOINCREMENT: seq comes from the
# log).
ARCHIVE_SCHEMA = SCHEMA.replace("PRIMARY KEY AUTOINCREMENT", "PRIMARY KEY")

#: Audit rows are kept this many days in the log, then moved to the day's archive file.
DEFAULT_KEEP_DAYS = 90.0
#: Rows moved per transaction: the writers wait for one batch at most (a few milliseconds).
ARCHIVE_BATCH = 1000
_COLUMNS = "seq, ts, kind, plan_id, command_id, session, payload"

KINDS = (
    "plan",
    "approval",
    "rejection",
    "command",
    "ack",
    "fault",
    "cycle",
    "estop",
    "state",
    "recovery",
    "hold",
)


def default_audit_path() -> Path:
    """``$MULTICUP_STATE_DIR/audit.db``, by default ``~/.local/state/multicup/audit.db``."""
    base = os.environ.get("MULTICUP_STATE_DIR") or str(Path.home() / ".local/state/multicup")
    return Path(base) / "audit.db"


@dataclass(frozen=True)
class UnfinishedCycle:
    """A pick cycle with a start row and no end row: the process that ran it ended mid-cycle.

    Attributes:
        cycle_id: the cycle (approval) id.
        plan_id, session: from the start row.
        started: Unix seconds of the start row.
        last_step: the last step recorded ("" when none was), e.g. "lift".
        last_step_ok: whether that step had passed.
        last_step_state: "passed", "failed" or "started" (the process ended during it).
        recovered: a bridge brought the cell to a safe state afterwards (a recovery row).
        acknowledged: an operator acknowledged the recovery.
    """

    cycle_id: str
    plan_id: str | None
    session: str | None
    started: float
    last_step: str
    last_step_ok: bool
    recovered: bool
    acknowledged: bool
    last_step_state: str = ""

    def line(self) -> str:
        t = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started))
        how = self.last_step_state or ("passed" if self.last_step_ok else "failed")
        if how == "started":
            how = "started, not finished"
        step = f"last step {self.last_step!r} ({how})"
        if not self.last_step:
            step = "no step recorded"
        state = (
            "recovered and acknowledged"
            if self.acknowledged
            else ("recovered, awaiting acknowledgement" if self.recovered else "not recovered")
        )
        return (
            f"cycle {self.cycle_id} plan {self.plan_id} by {self.session} started {t}: "
            f"unfinished (process ended mid-cycle), {step}; {state}"
        )


@dataclass(frozen=True)
class Event:
    """One audit row."""

    seq: int
    ts: float
    kind: str
    plan_id: str | None
    command_id: str | None
    session: str | None
    payload: dict[str, Any]

    def line(self) -> str:
        t = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.ts))
        ids = " ".join(
            f"{k}={v}"
            for k, v in (
                ("plan", self.plan_id),
                ("cmd", self.command_id),
                ("session", self.session),
            )
            if v
        )
        body = json.dumps(self.payload, separators=(",", ":"))
        if len(body) > 160:
            body = body[:157] + "..."
        return f"{self.seq:6d} {t}.{int(self.ts % 1 * 1000):03d} {self.kind:<9s} {ids} {body}"


class AuditLog:
    """Append-only event log in one SQLite file (thread-safe).

    ``keep_days``: rows older than this are moved to the archives (:meth:`archive_old`), soon
    after the start and then every ``archive_every_s``, in the checkpoint thread (0: only when
    :meth:`archive_old` is called); ``keep_days`` None keeps every row in the log.
    """

    def __init__(
        self,
        path: str | Path,
        keep_days: float | None = DEFAULT_KEEP_DAYS,
        archive_every_s: float = 3600.0,
    ) -> None:
        if keep_days is not None and not keep_days > 0:
            raise ValueError(f"audit keep_days: found {keep_days!r}, expected > 0 or None")
        self.path = Path(path)
        self.keep_days = keep_days
        self._lock = threading.Lock()
        self._db = open_sqlite(self.path, "FULL")
        self._synced = True
        self._db.executescript(SCHEMA)
        self._migrate()
        self._checkpointer = Checkpointer(
            self.path,
            self._db,
            maintain=self._maintain if keep_days and archive_every_s else None,
            maintain_every_s=archive_every_s,
        )

    def _migrate(self) -> None:
        """Make the open-cycles and counts tables of a log that predates them, filled by one
        scan of its rows (once: later starts find the tables)."""
        if not self._missing_tables():
            return
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            missing = self._missing_tables()  # another process may have just made them
            if "open_cycles" in missing:
                db.execute(OPEN_CYCLES.replace("CREATE TABLE", "CREATE TABLE IF NOT EXISTS"))
                opened: dict[str, tuple[int, str | None]] = {}
                for seq, plan_id, cid, payload in db.execute(
                    "SELECT seq, plan_id, command_id, payload FROM events "
                    "WHERE kind = 'cycle' ORDER BY seq"
                ):
                    what = json.loads(payload).get("event")
                    if what == "start" and cid is not None:
                        opened[cid] = (seq, plan_id)
                    elif what == "end":
                        opened.pop(cid, None)
                db.executemany(
                    "INSERT INTO open_cycles (cycle_id, seq, plan_id) VALUES (?, ?, ?)",
                    [(cid, seq, plan_id) for cid, (seq, plan_id) in opened.items()],
                )
            if "counts" in missing:
                db.execute(COUNTS.replace("CREATE TABLE", "CREATE TABLE IF NOT EXISTS"))
                db.execute(
                    "INSERT INTO counts (kind, n) SELECT kind, count(*) FROM events GROUP BY kind"
                )
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise

    def _missing_tables(self) -> set[str]:
        have = {
            r[0]
            for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' "
                "AND name IN ('open_cycles', 'counts')"
            )
        }
        return {"open_cycles", "counts"} - have

    def append(
        self,
        kind: str,
        payload: dict[str, Any] | None = None,
        *,
        plan_id: str | None = None,
        command_id: str | None = None,
        session: str | None = None,
        sync: bool = True,
    ) -> int:
        """Append one row; returns its sequence number. ``sync``: fsync it (and everything
        before it) before returning; otherwise it is synced with the next synced row."""
        if kind not in KINDS:
            raise ValueError(f"audit kind {kind!r}: expected one of {KINDS}")
        payload = payload or {}
        body = json.dumps(payload, default=_jsonable, separators=(",", ":"))
        with self._lock:
            if sync != self._synced:
                self._db.execute(f"PRAGMA synchronous={'FULL' if sync else 'NORMAL'}")
                self._synced = sync
            seq = self._insert(kind, body, plan_id, command_id, session, payload.get("event"))
            self._checkpointer.committed()
            return seq

    def _insert(
        self,
        kind: str,
        body: str,
        plan_id: str | None,
        command_id: str | None,
        session: str | None,
        event: object = None,
    ) -> int:
        """One row, its count and its cycle's open/closed state in one transaction (the
        caller holds the lock)."""
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            cur = db.execute(
                "INSERT INTO events (ts, kind, plan_id, command_id, session, payload) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (time.time(), kind, plan_id, command_id, session, body),
            )
            seq = int(cur.lastrowid or 0)
            db.execute(
                "INSERT INTO counts (kind, n) VALUES (?, 1) "
                "ON CONFLICT (kind) DO UPDATE SET n = n + 1",
                (kind,),
            )
            if kind == "cycle" and command_id is not None:
                if event == "start":
                    db.execute(
                        "INSERT OR REPLACE INTO open_cycles (cycle_id, seq, plan_id) "
                        "VALUES (?, ?, ?)",
                        (command_id, seq, plan_id),
                    )
                elif event == "end":
                    db.execute("DELETE FROM open_cycles WHERE cycle_id = ?", (command_id,))
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        return seq

    def events(
        self,
        *,
        kind: str | None = None,
        plan_id: str | None = None,
        command_id: str | None = None,
        since: int = 0,
        limit: int | None = None,
    ) -> list[Event]:
        """Rows after ``since`` (a sequence number) in order, filtered by the ids and kind
        given, at most ``limit``."""
        with self._lock:
            return select_events(self._db, kind, plan_id, command_id, since, limit)

    def count(self, kind: str) -> int:
        """Rows of ``kind`` appended to this log since it was made (archived ones included),
        read from a counter: constant time at any length."""
        with self._lock:
            row = self._db.execute("SELECT n FROM counts WHERE kind = ?", (kind,)).fetchone()
        return int(row[0]) if row else 0

    def last_seq(self) -> int:
        """The sequence number of the newest row ever appended (0 for a new log)."""
        with self._lock:
            row = self._db.execute(
                "SELECT seq FROM sqlite_sequence WHERE name = 'events'"
            ).fetchone()
        return int(row[0]) if row else 0

    def tail(self, n: int) -> list[Event]:
        """The newest ``n`` rows, oldest first, read from the end of the log."""
        with self._lock:
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM events ORDER BY seq DESC LIMIT ?", (n,)
            ).fetchall()
        return [_event(r) for r in reversed(rows)]

    def unfinished_cycles(self) -> list[UnfinishedCycle]:
        """Cycles with a start row and no end row, oldest first, with their last step and
        whether a recovery was recorded and acknowledged: from the open-cycles table and the
        rows of those cycles only."""
        with self._lock:
            opened = self._db.execute(
                "SELECT o.cycle_id, e.ts, e.plan_id, e.session FROM open_cycles o "
                "JOIN events e ON e.seq = o.seq ORDER BY o.seq"
            ).fetchall()
            rows = {
                cid: self._db.execute(
                    "SELECT kind, payload FROM events WHERE command_id = ? "
                    "AND +kind IN ('cycle', 'recovery') ORDER BY seq",
                    (cid,),
                ).fetchall()
                for cid, *_ in opened
            }
        out = []
        for cid, ts, plan_id, session in opened:
            step, how = "", ""
            recovered = acked = False
            for kind, payload in rows[cid]:
                ev = json.loads(payload)
                what = ev.get("event")
                if kind == "recovery":
                    if what == "acknowledged":
                        acked = True
                    else:
                        recovered = True
                elif what == "step":
                    ok = bool(ev.get("ok", False))
                    step, how = str(ev.get("name", "")), "passed" if ok else "failed"
                elif what == "step start":
                    step, how = str(ev.get("name", "")), "started"
            out.append(
                UnfinishedCycle(
                    cid, plan_id, session, ts, step, how == "passed", recovered, acked, how
                )
            )
        return out

    # -- retention ---------------------------------------------------------------------------
    def archives(self) -> list[Path]:
        """This log's archive files, oldest day first."""
        return archive_files(self.path)

    def archive_old(self, now: float | None = None, stop: threading.Event | None = None) -> int:
        """Move the rows older than ``keep_days`` to the archive file of their day (UTC), a
        batch per transaction; returns how many moved. The rows of a cycle still open (its
        cycle and recovery rows, and its plan's rows) stay in the log: an unfinished cycle is
        found and replayed from the log alone. A row is copied (and the copy committed)
        before it is deleted here: a crash in between leaves it in both, and the next run
        skips the copy."""
        if self.keep_days is None:
            return 0
        cutoff = (time.time() if now is None else now) - self.keep_days * 86400.0
        moved = 0
        after = 0
        done = False
        while not done and (stop is None or not stop.is_set()):
            # The oldest rows first, up to the first one inside the window: rows are appended
            # in time order, so this reads the rows to move and one more, never the whole log.
            with self._lock:
                rows = self._db.execute(
                    f"SELECT {_COLUMNS} FROM events WHERE seq > ? ORDER BY seq LIMIT ?",
                    (after, ARCHIVE_BATCH),
                ).fetchall()
                keep_cycles = {r[0] for r in self._db.execute("SELECT cycle_id FROM open_cycles")}
                keep_plans = {
                    r[0]
                    for r in self._db.execute(
                        "SELECT plan_id FROM open_cycles WHERE plan_id IS NOT NULL"
                    )
                }
            young = next((k for k, r in enumerate(rows) if r[1] >= cutoff), None)
            done = young is not None or len(rows) < ARCHIVE_BATCH
            rows = rows[:young]
            if not rows:
                break
            after = rows[-1][0]
            batch = [r for r in rows if r[4] not in keep_cycles and r[3] not in keep_plans]
            by_day: dict[str, list[tuple[Any, ...]]] = {}
            for r in batch:
                by_day.setdefault(time.strftime("%Y-%m-%d", time.gmtime(r[1])), []).append(r)
            for day, day_rows in by_day.items():
                _write_archive(archive_path(self.path, day), day_rows)
            with self._lock:
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    self._db.executemany(
                        "DELETE FROM events WHERE seq = ?", [(r[0],) for r in batch]
                    )
                    self._db.execute("COMMIT")
                except BaseException:
                    self._db.execute("ROLLBACK")
                    raise
            moved += len(batch)
        if moved:
            with self._lock:
                give_back_free_pages(self._db)
        return moved

    def _maintain(self, stop: threading.Event) -> None:
        self.archive_old(stop=stop)

    def close(self) -> None:
        self._checkpointer.close()
        with self._lock:
            if not self._synced:  # the queued rows reach the disk before the log closes
                self._db.execute("PRAGMA synchronous=FULL")
                self._insert("state", '{"what":"audit closed"}', None, None, None)
            self._db.close()


def select_events(
    db: sqlite3.Connection,
    kind: str | None = None,
    plan_id: str | None = None,
    command_id: str | None = None,
    since: int = 0,
    limit: int | None = None,
) -> list[Event]:
    """The rows of a log or an archive connection ``db`` (see :meth:`AuditLog.events`)."""
    q = f"SELECT {_COLUMNS} FROM events WHERE seq > ?"
    args: list[Any] = [since]
    # With an id given, its index is the one to use: "+kind" keeps SQLite from taking the
    # kind index instead (every row of that kind) for a query about one command or plan.
    by_id = plan_id is not None or command_id is not None
    for col, val in (
        ("+kind" if by_id else "kind", kind),
        ("plan_id", plan_id),
        ("command_id", command_id),
    ):
        if val is not None:
            q += f" AND {col} = ?"
            args.append(val)
    q += " ORDER BY seq"
    if limit is not None:
        q += " LIMIT ?"
        args.append(limit)
    return [_event(r) for r in db.execute(q, args).fetchall()]


def _event(r: Any) -> Event:
    return Event(r[0], r[1], r[2], r[3], r[4], r[5], json.loads(r[6]))


def archive_path(log: Path, day: str) -> Path:
    """The archive of ``log``'s rows of UTC day ``day`` (YYYY-MM-DD): ``audit-DAY.db`` beside
    ``audit.db``."""
    return log.with_name(f"{log.stem}-{day}.db")


def archive_files(log: str | Path) -> list[Path]:
    """The archive files of ``log``, oldest day first."""
    p = Path(log)
    return sorted(p.parent.glob(f"{p.stem}-[0-9][0-9][0-9][0-9]-[0-9][0-9]-[0-9][0-9].db"))


def _write_archive(path: Path, rows: list[tuple[Any, ...]]) -> None:
    create_private(path)
    db = sqlite3.connect(str(path), timeout=10.0, isolation_level=None)
    try:
        db.executescript(ARCHIVE_SCHEMA)
        db.execute("PRAGMA synchronous=FULL")
        db.execute("BEGIN IMMEDIATE")
        db.executemany(
            f"INSERT OR IGNORE INTO events ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?)", rows
        )
        db.execute("COMMIT")
    finally:
        db.close()


def read_events(
    log: str | Path,
    *,
    archives: bool = False,
    kind: str | None = None,
    plan_id: str | None = None,
    command_id: str | None = None,
    since: int = 0,
    limit: int | None = None,
) -> list[Event]:
    """Rows of ``log`` (read only), with ``archives`` those of its archive files too, in
    sequence order (filters as :meth:`AuditLog.events`). The rows of a cycle left open stay
    in the log while later ones are archived: the files are merged by sequence number."""
    out: list[Event] = []
    for f in [*(archive_files(log) if archives else []), Path(log)]:
        db = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
        try:
            out += select_events(db, kind, plan_id, command_id, since, limit)
        finally:
            db.close()
    out.sort(key=lambda e: e.seq)
    return out if limit is None else out[:limit]


@dataclass(frozen=True)
class FileStats:
    """One file of an audit log: its path, bytes of the file and of its WAL, rows per kind."""

    path: Path
    size: int
    wal_size: int
    rows: dict[str, int]


def file_stats(path: Path) -> FileStats:
    """Sizes and rows per kind of one log or archive file (reads every row's kind: a command
    for an operator, never on a hot path)."""
    wal = path.with_name(path.name + "-wal")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = dict(db.execute("SELECT kind, count(*) FROM events GROUP BY kind").fetchall())
    finally:
        db.close()
    return FileStats(path, path.stat().st_size, wal.stat().st_size if wal.exists() else 0, rows)


def _jsonable(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer | np.floating | np.bool_):
        return o.item()
    return str(o)
