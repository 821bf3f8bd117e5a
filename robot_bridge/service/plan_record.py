"""The request record a cell's planner workers share: each request id is claimed before it is
planned and its reply stored, so that no id is planned twice (SQLite in the state directory).

A reply is kept ``keep_s`` (the cell config's ``[records] plan_keep_minutes``, default 10
minutes): a repeat after that is planned again, as a new request would be. A request still
being planned is never pruned."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from robot_bridge.sqlite_store import Checkpointer, give_back_free_pages, open_sqlite
from robot_bridge.state_dir import default_state_dir

#: Seconds a finished request's reply is kept.
DEFAULT_KEEP_S = 600.0


class PlanRecord:
    """Request ids and replies shared by a cell's workers (one SQLite file). Pruned soon after
    the start and then every ``prune_every_s`` (by default ``keep_s / 10``, at most an hour)
    in its checkpoint thread; 0: only when :meth:`prune` is called."""

    def __init__(
        self, path: str | Path, keep_s: float = DEFAULT_KEEP_S, prune_every_s: float | None = None
    ) -> None:
        if not keep_s > 0:
            raise ValueError(f"plan record keep_s: found {keep_s!r}, expected > 0")
        self.path = Path(path)
        self.keep_s = keep_s
        self._lock = threading.Lock()
        # NORMAL: a lost reply only means the request is planned again after a power loss.
        self._db = open_sqlite(self.path, "NORMAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS plans (id TEXT PRIMARY KEY, worker TEXT NOT NULL, "
            "state TEXT NOT NULL, reply TEXT, ts REAL NOT NULL)"
        )
        self._checkpointer = Checkpointer(
            self.path,
            self._db,
            maintain=(lambda stop: self.prune()) if prune_every_s != 0 else None,
            maintain_every_s=prune_every_s or min(3600.0, max(1.0, keep_s / 10)),
        )

    def claim(self, rid: str, worker: str) -> tuple[str, str, str | None]:
        """Claim ``rid`` for ``worker``: returns (state, owner, reply); state "new" when this
        call claimed it, else the record's "running" or "done"."""
        with self._lock:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO plans (id, worker, state, ts) VALUES (?, ?, 'running', ?)",
                (rid, worker, time.time()),
            )
            self._checkpointer.committed()
            if cur.rowcount == 1:
                return "new", worker, None
            row = self._db.execute(
                "SELECT state, worker, reply FROM plans WHERE id = ?", (rid,)
            ).fetchone()
        return str(row[0]), str(row[1]), row[2]

    def take_over(self, rid: str, old: str, new: str) -> bool:
        with self._lock:
            cur = self._db.execute(
                "UPDATE plans SET worker = ?, ts = ? WHERE id = ? AND worker = ? AND "
                "state = 'running'",
                (new, time.time(), rid, old),
            )
            self._checkpointer.committed()
            return cur.rowcount == 1

    def finish(self, rid: str, reply: str) -> None:
        with self._lock:
            self._db.execute(
                "UPDATE plans SET state = 'done', reply = ?, ts = ? WHERE id = ?",
                (reply, time.time(), rid),
            )
            self._checkpointer.committed()

    def prune(self, now: float | None = None) -> int:
        """Delete the finished requests older than ``keep_s``; returns how many."""
        cutoff = (time.time() if now is None else now) - self.keep_s
        with self._lock:
            cur = self._db.execute("DELETE FROM plans WHERE state = 'done' AND ts < ?", (cutoff,))
            if cur.rowcount:
                give_back_free_pages(self._db)
            return int(cur.rowcount)

    def close(self) -> None:
        self._checkpointer.close()
        with self._lock:
            self._db.close()


def record_path(cell: str) -> Path:
    return default_state_dir() / "planner" / f"{cell}.db"
