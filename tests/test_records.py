"""The controllers' command records and the planner's request record stay bounded: a time
window for commands (refused outside it, answered from the record inside it), minutes for
replies; what is still running is never pruned; the cell config's [records] table."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest

from robot_bridge.cell_config import CellConfig
from robot_bridge.controllers.command_record import CommandRecord, StaleCommandError
from robot_bridge.controllers.controller import CommandServer, Faults
from robot_bridge.errors import CellConfigError
from robot_bridge.protocol.messages import Ack, ValveCommand, decode
from robot_bridge.service.plan_record import PlanRecord

HOUR = 3600.0


class _Query:
    """A Zenoh query as the command server sees it: a payload, and the replies it was sent."""

    def __init__(self, body: str) -> None:
        self.payload = self
        self.key_expr = "k"
        self.body = body.encode()
        self.replies: list[Ack] = []

    def to_bytes(self) -> bytes:
        return self.body

    def reply(self, _key: Any, body: str) -> None:
        self.replies.append(decode(body, Ack))


class _Session:
    def declare_queryable(self, _key: str, _cb: Any) -> Any:
        return self

    def undeclare(self) -> None:
        pass


def _answer(server: CommandServer, cmd: ValveCommand) -> Ack:
    q = _Query(cmd.to_json())
    server._on_query(q)
    deadline = time.monotonic() + 10.0
    while not q.replies and time.monotonic() < deadline:
        time.sleep(0.005)
    (ack,) = q.replies
    return ack


def test_a_command_outside_the_window_is_rejected_and_a_repeat_inside_it_answered(
    tmp_path: Path,
) -> None:
    ran: list[str] = []

    def execute(msg: ValveCommand) -> Ack:
        ran.append(msg.id)
        return Ack(msg.id, True, "done")

    server = CommandServer(
        _Session(),
        "k",
        ValveCommand,
        execute,
        Faults(),
        record_path=tmp_path / "valve.db",
        record_window_s=HOUR,
    )
    try:
        now = time.time()
        fresh = ValveCommand("c1", "p", "s", "bridge", {}, ts=now - 10)
        assert _answer(server, fresh).status == "done"
        again = _answer(server, fresh)
        assert again.status == "done" and again.duplicate
        for ts in (now - 2 * HOUR, now + 2 * HOUR):
            stale = ValveCommand(f"old{ts:.0f}", "p", "s", "bridge", {}, ts=ts)
            ack = _answer(server, stale)
            assert ack.status == "rejected" and "window" in ack.reason
        assert ran == ["c1"]
        assert len(server.record) == 1  # a refusal is not recorded
    finally:
        server.close()


def test_pruning_keeps_the_window_and_what_is_still_running(tmp_path: Path) -> None:
    path = tmp_path / "arm.db"
    r = CommandRecord(path, window_s=HOUR, prune_every_s=0)
    now = time.time()
    assert r.claim("old", now - 1000) and r.claim("running", now - 1000)
    r.put("old", Ack("old", True, "done"))
    assert r.claim("ahead", now + 1000)  # the bridge's clock a little ahead: kept for longer
    r.put("ahead", Ack("ahead", True, "done"))
    with pytest.raises(StaleCommandError):
        r.claim("late", now - 2 * HOUR)
    assert r.prune(now + HOUR - 1) == 0  # every claim is inside the window still
    # an hour on, "old" (ts and claim more than the window ago) goes; "ahead" (its ts not yet)
    # and "running" stay
    assert r.prune(now + HOUR + 1) == 1
    assert r.prune(now + HOUR + 1) == 0
    r.close()
    with sqlite3.connect(path) as db:
        left = sorted(x[0] for x in db.execute("SELECT id FROM commands"))
        assert db.execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # incremental
    assert left == ["ahead", "running"]


def test_a_record_from_before_the_window_is_opened_and_pruned(tmp_path: Path) -> None:
    path = tmp_path / "arm.db"
    with sqlite3.connect(path) as db:
        db.execute(
            "CREATE TABLE commands (id TEXT PRIMARY KEY, state TEXT NOT NULL, ack TEXT, "
            "claimed_ts REAL NOT NULL, done_ts REAL) WITHOUT ROWID"
        )
        ack = Ack("a", True, "done").to_json()
        db.execute("INSERT INTO commands VALUES ('a', 'done', ?, 0, 0)", (ack,))
    r = CommandRecord(path, window_s=HOUR, prune_every_s=0)
    assert r.get("a") is not None and r.get("a").ok  # type: ignore[union-attr]
    assert r.prune() == 1
    r.close()


def test_planner_replies_are_pruned_after_their_minutes(tmp_path: Path) -> None:
    rec = PlanRecord(tmp_path / "plans.db", keep_s=600, prune_every_s=0)
    now = time.time()
    assert rec.claim("r1", "w1")[0] == "new"
    rec.finish("r1", '{"reply": 1}')
    assert rec.claim("r2", "w1")[0] == "new"  # still being planned
    assert rec.prune(now + 599) == 0
    assert rec.claim("r1", "w2") == ("done", "w1", '{"reply": 1}')
    assert rec.prune(now + 601) == 1
    assert rec.claim("r1", "w2")[0] == "new"  # planned again, as a new request
    assert rec.claim("r2", "w2")[0] == "running"
    rec.close()


def test_records_settings_come_from_the_cell_config() -> None:
    cell = CellConfig.load("default")
    assert (cell.records.audit_keep_days, cell.records.command_window_s) == (90, 86400)
    assert cell.records.plan_keep_minutes == 10
    with pytest.raises(CellConfigError, match=r"records\.command_window_s"):
        CellConfig.from_dict({**_default_dict(), "records": {"command_window_s": 0}}, "test.toml")


def _default_dict() -> dict[str, Any]:
    from planner.tomlio import read_toml
    from static import static_path

    return read_toml(static_path("cells", "default.toml"), "cell config")
