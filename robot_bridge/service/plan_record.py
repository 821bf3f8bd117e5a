"""The request record a cell's planner workers share: each request id is claimed before it is
planned and its reply stored, so that no id is planned twice (SQLite in the state directory)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from robot_bridge.sqlite_store import open_sqlite
from robot_bridge.state_dir import default_state_dir


class PlanRecord:
    """Request ids and replies shared by a cell's workers (one SQLite file)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        # NORMAL: a lost reply only means the request is planned again after a power loss.
        self._db = open_sqlite(self.path, "NORMAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS plans (id TEXT PRIMARY KEY, worker TEXT NOT NULL, "
            "state TEXT NOT NULL, reply TEXT, ts REAL NOT NULL)"
        )

    def claim(self, rid: str, worker: str) -> tuple[str, str, str | None]:
        """Claim ``rid`` for ``worker``: returns (state, owner, reply); state "new" when this
        call claimed it, else the record's "running" or "done"."""
        with self._lock:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO plans (id, worker, state, ts) VALUES (?, ?, 'running', ?)",
                (rid, worker, time.time()),
            )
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
            return cur.rowcount == 1

    def finish(self, rid: str, reply: str) -> None:
        with self._lock:
            self._db.execute(
                "UPDATE plans SET state = 'done', reply = ?, ts = ? WHERE id = ?",
                (reply, time.time(), rid),
            )

    def close(self) -> None:
        with self._lock:
            self._db.close()


def record_path(cell: str) -> Path:
    return default_state_dir() / "planner" / f"{cell}.db"
