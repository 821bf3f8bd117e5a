"""The bridge's dead-man and crash recovery: kill -9 the process that holds the bridge in the
middle of a cycle, then start a bridge again on the same audit log (real Zenoh on 127.0.0.1)."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import fast_cell
from child_process import spawn

from planner import Gripper, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.errors import BridgeError
from robot_bridge.sim import SimCell

REPO = Path(__file__).resolve().parents[1]
CHILD = Path(__file__).with_name("bridge_child.py")


def kill_bridge_at(sim: SimCell, db: Path, step: str, delay: float) -> float:
    """Run a bridge process, kill -9 it ``delay`` s after ``step`` started; returns when."""
    proc = spawn(
        [sys.executable, str(CHILD), sim.cell.zenoh.router_endpoint, str(db)], PYTHONPATH=str(REPO)
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, "the bridge process ended before the step"
            if line.strip() == f"STEP {step}":
                break
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        return time.monotonic()
    finally:
        proc.wait(10)


def wait_for(cond, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


@pytest.mark.parametrize(("step", "held"), [("approach", False), ("lift", True)])
def test_killed_bridge_stops_the_arm_and_valves_follow_the_rule(
    tmp_path: Path, step: str, held: bool
) -> None:
    cell = fast_cell()
    db = tmp_path / "audit.db"
    with SimCell(cell, builtin_scene("bin")) as sim:
        killed = kill_bridge_at(sim, db, step, 0.05)
        lease = cell.zenoh.lease_ms / 1000
        assert wait_for(lambda: bool(sim.arm.bridge_lost_events), lease + 1.0)
        assert wait_for(lambda: sim.arm.phase != "moving", 1.0)
        assert sim.arm.bridge_lost_events[0] - (time.time() - (time.monotonic() - killed)) < (
            lease + 1.0
        )
        q = sim.arm.q.copy()
        time.sleep(0.3)
        assert np.allclose(sim.arm.q, q), "the arm went on moving without its bridge"
        # Valves: a held part stays held; with nothing held every cup is off.
        assert wait_for(lambda: sim.valve.bridge_lost_events != [], 1.0)
        assert sim.valve.on == [held, held]

        # A new bridge on the same audit log finds the unfinished cycle and recovers.
        log = AuditLog(db)
        (u,) = log.unfinished_cycles()
        assert u.last_step and not u.acknowledged
        bridge = Bridge(cell, log, reach=sim.reach)
        try:
            rec = bridge.recovery
            assert rec is not None and rec.cycle_id == u.cycle_id
            assert "process ended mid-cycle" in rec.message
            assert bridge.held == ((0, 1) if held else ())
            assert sim.valve.on == [held, held]
            assert [e.payload["event"] for e in log.events(kind="recovery")] == ["recovered"]
            g = plan(builtin_scene("bin"), Gripper.load("two_cup"), PlannerConfig()).best
            assert g is not None
            aid = bridge.approve(g, "plan-2", "scene-2", "op-2")
            with pytest.raises(BridgeError, match="acknowledge"):
                bridge.execute(aid, g, "plan-2", "scene-2", "op-2")
            bridge.acknowledge_recovery("op-2")
            assert bridge.recovery is None
            assert [e.payload["event"] for e in log.events(kind="recovery")] == [
                "recovered",
                "acknowledged",
            ]
            if held:
                with pytest.raises(BridgeError, match="held"):
                    bridge.execute(aid, g, "plan-2", "scene-2", "op-2")
                placed = bridge.hold_action("place", "op-2")
                assert placed.ok, placed.reason
                assert sim.valve.on == [False, False] and bridge.held == ()
            assert bridge.execute(aid, g, "plan-2", "scene-2", "op-2").ok
        finally:
            bridge.close()
        # A restart after the acknowledgement does not recover again.
        again = Bridge(cell, AuditLog(db), reach=sim.reach)
        assert again.recovery is None
        again.close()


def test_audit_shows_an_unfinished_cycle(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from console.cli import main

    cell = fast_cell()
    db = tmp_path / "audit.db"
    with SimCell(cell, builtin_scene("bin")) as sim:
        kill_bridge_at(sim, db, "pregrasp", 0.05)
    (u,) = AuditLog(db).unfinished_cycles()
    # Killed during pregrasp (or, on a loaded machine, just after it): the last step is there.
    assert u.last_step in ("pregrasp", "valves on") and not u.recovered
    step = f"last step {u.last_step!r} ("
    assert main(["audit", "replay", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert f"cycle {u.cycle_id} (pick)" in out and "unfinished (process ended mid-cycle)" in out
    assert step in out and "not recovered" in out
    assert main(["audit", "list", "--db", str(db), "--kind", "cycle"]) == 0
    out = capsys.readouterr().out
    assert "UNFINISHED" in out and step in out
