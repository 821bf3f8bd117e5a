"""The audit log's bookkeeping: open cycles, counters, the tail, and retention to archives."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from robot_bridge.audit import SCHEMA, AuditLog, archive_files, read_events

DAY = 86400.0


def _old_log(path: Path) -> None:
    """A log as written before the open-cycles and counts tables (and the kind index)."""
    db = sqlite3.connect(path, isolation_level=None)
    db.executescript(SCHEMA.replace("CREATE INDEX IF NOT EXISTS events_kind ON events(kind);", ""))
    rows = [
        ("cycle", "c1", {"event": "start"}),
        ("cycle", "c1", {"event": "end", "ok": True}),
        ("cycle", "c2", {"event": "start"}),
        ("cycle", "c2", {"event": "step", "name": "approach", "ok": True}),
        ("cycle", "c2", {"event": "step start", "name": "lift"}),
        ("recovery", "c2", {"event": "recovered"}),
    ]
    for kind, cid, ev in rows:
        db.execute(
            "INSERT INTO events (ts, kind, plan_id, command_id, session, payload) "
            "VALUES (?, ?, 'p', ?, 's', ?)",
            (time.time(), kind, cid, json.dumps(ev)),
        )
    db.close()


def _cycle(log: AuditLog, cid: str, plan: str, end: bool = True) -> None:
    log.append("plan", {"n": 1}, plan_id=plan)
    log.append("cycle", {"event": "start"}, plan_id=plan, command_id=cid)
    log.append("cycle", {"event": "step", "name": "lift", "ok": True}, plan_id=plan, command_id=cid)
    if end:
        log.append("cycle", {"event": "end", "ok": True}, plan_id=plan, command_id=cid)


def _age(path: Path, seconds: float) -> None:
    """Every row of ``path`` made ``seconds`` older."""
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("UPDATE events SET ts = ts - ?", (seconds,))
    db.close()


def test_unfinished_cycles_come_from_the_open_cycles_table(tmp_path: Path) -> None:
    log = AuditLog(tmp_path / "a.db")
    _cycle(log, "done", "p1")
    _cycle(log, "open", "p2", end=False)
    (u,) = log.unfinished_cycles()
    assert (u.cycle_id, u.plan_id, u.last_step, u.last_step_state) == (
        "open",
        "p2",
        "lift",
        "passed",
    )
    assert [r[0] for r in log._db.execute("SELECT cycle_id FROM open_cycles")] == ["open"]
    log.append("cycle", {"event": "end", "ok": False}, plan_id="p2", command_id="open")
    assert log.unfinished_cycles() == []
    log.close()


def test_an_old_log_is_migrated_once_by_a_scan(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    _old_log(path)
    log = AuditLog(path)
    (u,) = log.unfinished_cycles()
    assert (u.cycle_id, u.last_step, u.last_step_state, u.recovered) == (
        "c2",
        "lift",
        "started",
        True,
    )
    assert log.count("cycle") == 5 and log.count("recovery") == 1
    log.close()
    again = AuditLog(path)  # the tables are there now: nothing to migrate, same answer
    assert [c.cycle_id for c in again.unfinished_cycles()] == ["c2"]
    again.close()


def test_count_last_seq_and_tail(tmp_path: Path) -> None:
    log = AuditLog(tmp_path / "a.db")
    assert log.count("cycle") == 0 and log.last_seq() == 0 and log.tail(5) == []
    for k in range(10):
        log.append("state", {"k": k}, sync=False)
    log.append("cycle", {"event": "start"}, command_id="c")
    assert log.count("state") == 10 and log.count("cycle") == 1
    assert log.last_seq() == 11
    assert [e.payload.get("k") for e in log.tail(3)] == [8, 9, None]
    log.close()


def test_old_rows_move_to_an_archive_that_audit_list_reads(tmp_path: Path, capsys: object) -> None:
    from console.cli import main as multicup

    path = tmp_path / "audit.db"
    log = AuditLog(path, keep_days=None)
    _cycle(log, "old", "p-old")
    _cycle(log, "open", "p-open", end=False)  # a crashed cycle: kept, however old
    log.close()
    _age(path, 100 * DAY)
    log = AuditLog(path, keep_days=90, archive_every_s=0)
    _cycle(log, "new", "p-new")
    moved = log.archive_old()
    assert moved == 4
    (archive,) = archive_files(path)
    assert archive.name.startswith("audit-") and archive.stat().st_mode & 0o077 == 0
    live = {e.command_id for e in log.events(kind="cycle")}
    assert live == {"open", "new"}
    assert [u.cycle_id for u in log.unfinished_cycles()] == ["open"]
    assert log.count("cycle") == 8  # counted as appended, archived ones included
    assert log.archive_old() == 0  # nothing left to move
    log.close()
    every = read_events(path, archives=True, kind="cycle")
    assert [e.seq for e in every] == sorted(e.seq for e in every)
    assert {e.command_id for e in every} == {"old", "open", "new"}

    assert multicup(["audit", "list", "--db", str(path), "--kind", "cycle"]) == 0
    out = capsys.readouterr().out  # type: ignore[attr-defined]
    assert "cmd=old" not in out and "cmd=new" in out
    assert multicup(["audit", "list", "--db", str(path), "--kind", "cycle", "--archives"]) == 0
    out = capsys.readouterr().out  # type: ignore[attr-defined]
    assert "cmd=old" in out and "cmd=new" in out
    assert multicup(["audit", "replay", "--db", str(path), "--archives", "--cycle", "old"]) == 0
    out = capsys.readouterr().out  # type: ignore[attr-defined]
    assert "cycle old (pick) plan p-old" in out and "completed" in out


def test_audit_stats_prints_sizes_and_rows_per_kind(tmp_path: Path, capsys: object) -> None:
    from console.cli import main as multicup

    path = tmp_path / "audit.db"
    log = AuditLog(path, keep_days=None)
    _cycle(log, "old", "p-old")
    log.close()
    _age(path, 100 * DAY)
    log = AuditLog(path, keep_days=90, archive_every_s=0)
    _cycle(log, "new", "p-new")
    log.archive_old()
    log.close()
    assert multicup(["audit", "stats", "--db", str(path)]) == 0
    out = capsys.readouterr().out  # type: ignore[attr-defined]
    lines = out.splitlines()
    assert any("audit.db" in ln and "wal" in ln for ln in lines)
    assert any(archive_files(path)[0].name in ln for ln in lines)
    assert "cycle 3" in out and "plan 1" in out
    assert "total" in out and "cycle 6" in out


def test_archiving_goes_in_batches_and_stops_at_the_first_young_row(
    tmp_path: Path, monkeypatch: object
) -> None:
    import robot_bridge.audit as audit

    monkeypatch.setattr(audit, "ARCHIVE_BATCH", 3)  # type: ignore[attr-defined]
    path = tmp_path / "audit.db"
    log = AuditLog(path, keep_days=None)
    _cycle(log, "open", "p-open", end=False)
    for k in range(10):
        _cycle(log, f"c{k}", f"p{k}")
    log.close()
    _age(path, 100 * DAY)
    log = AuditLog(path, keep_days=90, archive_every_s=0)
    _cycle(log, "new", "p-new")
    assert log.archive_old() == 40
    assert {e.command_id for e in log.events(kind="cycle")} == {"open", "new"}
    log.close()
    assert len(read_events(path, archives=True)) == 3 + 40 + 4


def test_the_log_archives_on_its_own_soon_after_it_opens(tmp_path: Path) -> None:
    path = tmp_path / "audit.db"
    log = AuditLog(path, keep_days=None)
    _cycle(log, "old", "p-old")
    log.close()
    _age(path, 100 * DAY)
    log = AuditLog(path)  # the defaults: 90 days, archived in the checkpoint thread
    deadline = time.monotonic() + 30.0
    while log.events(kind="cycle") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert log.events(kind="cycle") == []
    log.close()
    assert len(read_events(path, archives=True, kind="cycle")) == 3
