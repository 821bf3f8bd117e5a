"""The audit log: every plan, approval, command, acknowledgement and fault, appended durably.

SQLite in WAL mode. A row appended with ``sync=True`` (the default) is committed with
synchronous=FULL: the WAL is fsynced, so it and every row before it are on disk when ``append``
returns. A row appended with ``sync=False`` is committed without the fsync: it survives a crash
of any process at once (it is in the file) and reaches the disk with the next synced row. The
bridge uses that as a write-ahead queue: acknowledgements and step rows are not synced on their
own, but every command row is, before the command goes out, so nothing moves before everything
that led to it is on disk (one fsync per command instead of three). Several processes may
append at once.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot_bridge.sqlite_store import Checkpointer, open_sqlite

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
"""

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
    """Append-only event log in one SQLite file (thread-safe)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._db = open_sqlite(self.path, "FULL")
        self._synced = True
        self._db.executescript(SCHEMA)
        self._checkpointer = Checkpointer(self.path, self._db)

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
        body = json.dumps(payload or {}, default=_jsonable, separators=(",", ":"))
        with self._lock:
            if sync != self._synced:
                self._db.execute(f"PRAGMA synchronous={'FULL' if sync else 'NORMAL'}")
                self._synced = sync
            cur = self._db.execute(
                "INSERT INTO events (ts, kind, plan_id, command_id, session, payload) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (time.time(), kind, plan_id, command_id, session, body),
            )
            self._checkpointer.committed()
            return int(cur.lastrowid or 0)

    def events(
        self,
        *,
        kind: str | None = None,
        plan_id: str | None = None,
        command_id: str | None = None,
        since: int = 0,
        limit: int | None = None,
    ) -> list[Event]:
        q = "SELECT seq, ts, kind, plan_id, command_id, session, payload FROM events WHERE seq > ?"
        args: list[Any] = [since]
        for col, val in (("kind", kind), ("plan_id", plan_id), ("command_id", command_id)):
            if val is not None:
                q += f" AND {col} = ?"
                args.append(val)
        q += " ORDER BY seq"
        if limit is not None:
            q += " LIMIT ?"
            args.append(limit)
        with self._lock:
            rows = self._db.execute(q, args).fetchall()
        return [Event(r[0], r[1], r[2], r[3], r[4], r[5], json.loads(r[6])) for r in rows]

    def unfinished_cycles(self) -> list[UnfinishedCycle]:
        """Cycles with a start row and no end row, oldest first, with their last step and
        whether a recovery was recorded and acknowledged."""
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, ts, plan_id, command_id, session, payload FROM events "
                "WHERE kind = 'cycle' ORDER BY seq"
            ).fetchall()
            rec_rows = self._db.execute(
                "SELECT command_id, payload FROM events WHERE kind = 'recovery'"
            ).fetchall()
        starts: dict[str, tuple[float, str | None, str | None]] = {}
        ended: set[str] = set()
        last: dict[str, tuple[str, str]] = {}
        for _seq, ts, plan_id, cid, session, payload in rows:
            ev = json.loads(payload)
            what = ev.get("event")
            if what == "start":
                starts[cid] = (ts, plan_id, session)
            elif what == "end":
                ended.add(cid)
            elif what == "step":
                ok = bool(ev.get("ok", False))
                last[cid] = (str(ev.get("name", "")), "passed" if ok else "failed")
            elif what == "step start":
                last[cid] = (str(ev.get("name", "")), "started")
        recovered: set[str] = set()
        acked: set[str] = set()
        for cid, payload in rec_rows:
            ev = json.loads(payload)
            (acked if ev.get("event") == "acknowledged" else recovered).add(cid)
        out = []
        for cid, (ts, plan_id, session) in starts.items():
            if cid in ended:
                continue
            step, how = last.get(cid, ("", ""))
            out.append(
                UnfinishedCycle(
                    cid,
                    plan_id,
                    session,
                    ts,
                    step,
                    how == "passed",
                    cid in recovered,
                    cid in acked,
                    how,
                )
            )
        return out

    def close(self) -> None:
        self._checkpointer.close()
        with self._lock:
            if not self._synced:  # the queued rows reach the disk before the log closes
                self._db.execute("PRAGMA synchronous=FULL")
                self._db.execute(
                    "INSERT INTO events (ts, kind, payload) VALUES (?, 'state', ?)",
                    (time.time(), '{"what":"audit closed"}'),
                )
            self._db.close()


def _jsonable(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer | np.floating | np.bool_):
        return o.item()
    return str(o)
