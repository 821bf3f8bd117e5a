"""The bridge and the simulated cell over real Zenoh sessions on 127.0.0.1."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import fast_cell
from child_process import spawn

from planner import Gripper, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.controllers.controller import Faults
from robot_bridge.cycle.pick_sequence import PICK_STEPS
from robot_bridge.errors import ApprovalError, BridgeError
from robot_bridge.network.zenoh_session import open_session
from robot_bridge.protocol.messages import Ack, ArmCommand, decode, new_id
from robot_bridge.sim import SimCell

SCENE = builtin_scene("bin")
GRASP = plan(SCENE, Gripper.load("two_cup"), PlannerConfig()).best


@pytest.fixture
def cell_and_bridge(tmp_path: Path) -> Iterator[tuple[SimCell, Bridge]]:
    cell = fast_cell()
    sim = SimCell(cell, SCENE, Faults(), Faults())
    bridge = Bridge(cell, AuditLog(tmp_path / "audit.db"), reach=sim.reach)
    assert bridge.wait_ready(5.0)
    yield sim, bridge
    bridge.close()
    sim.close()


def pick(bridge: Bridge, grasp=GRASP, plan_id: str = "plan-1"):  # type: ignore[no-untyped-def]
    aid = bridge.approve(grasp, plan_id, "scene-1", "op-1")
    return bridge.execute(aid, grasp, plan_id, "scene-1", "op-1")


def test_full_pick_opens_exactly_the_active_cups(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    assert GRASP is not None and GRASP.active.all()
    rep = pick(bridge)
    assert rep.ok, rep.reason
    # The README's sequence, in order: every step ran and passed.
    assert [s.name for s in rep.steps] == list(PICK_STEPS) and len(PICK_STEPS) == 11
    assert PICK_STEPS[:4] == ("approval", "controllers", "reachability", "pregrasp")
    assert all(s.ok for s in rep.steps)
    assert sim.valve.history == [{"0": "on", "1": "on"}, {"0": "off", "1": "off"}]
    kinds = [e.kind for e in bridge.audit.events()]
    assert kinds[0] == "approval" and kinds.count("command") == kinds.count("ack") == 8
    assert np.allclose(sim.arm.q, bridge.cell.home_q, atol=1e-6)


def test_single_active_cup_leaves_the_other_closed(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    single = plan(builtin_scene("sphere"), Gripper.load("two_cup")).best
    assert single is not None and single.active_cups in ([0], [1])
    scene_sphere = builtin_scene("sphere")
    sim.valve.close()
    from robot_bridge.sim import SimValve

    sim.valve = SimValve(bridge.cell, type(sim.reach)(bridge.cell), scene_sphere)
    time.sleep(0.3)
    assert bridge.wait_ready(5.0)
    rep = pick(bridge, single)
    assert rep.ok, rep.reason
    on = sim.valve.history[0]
    assert [k for k, v in on.items() if v == "on"] == [str(single.active_cups[0])]


def test_no_motion_without_an_approval_record(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    _sim, bridge = cell_and_bridge
    with pytest.raises(ApprovalError, match="no approval record"):
        bridge.execute("made-up", GRASP, "plan-1", "scene-1", "op-1")
    assert bridge.audit.events(kind="command") == []
    aid = bridge.approve(GRASP, "plan-1", "scene-1", "op-1")
    with pytest.raises(ApprovalError, match="plan"):
        bridge.execute(aid, GRASP, "another-plan", "scene-1", "op-1")
    assert bridge.execute(aid, GRASP, "plan-1", "scene-1", "op-1").ok
    with pytest.raises(ApprovalError, match="already used"):
        bridge.execute(aid, GRASP, "plan-1", "scene-1", "op-1")


def test_leaking_cup_stops_before_lift(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    sim.valve.faults.leak_cup = 1
    rep = pick(bridge)
    assert not rep.ok
    assert rep.steps[-1].name == "part present" and "cup 1" in rep.reason
    assert "lift" not in [s.name for s in rep.steps]
    # Safe state: the arm was stopped; cup 0 reported a part, so it stays on (switching it off
    # would drop the part); the leaking cup 1 went off.
    assert sim.valve.history[-1] == {"1": "off"}
    assert sim.valve.on == [True, False]
    assert rep.held == (0,) and bridge.held == (0,) and "part held on cups [0]" in rep.stopped_at
    faults = bridge.audit.events(kind="fault")
    assert any("cycle stopped" in e.payload["what"] for e in faults)
    # Nothing else starts while the part is held; the operator's release is recorded.
    with pytest.raises(BridgeError, match="held"):
        pick(bridge, plan_id="plan-2")
    rel = bridge.hold_action("release", "op-1")
    assert rel.ok and rel.held == () and sim.valve.on == [False, False]
    hold = bridge.audit.events(kind="hold")
    assert [(e.payload["action"], e.session) for e in hold] == [("release", "op-1")]
    sim.valve.faults.leak_cup = None
    assert pick(bridge, plan_id="plan-3").ok


def test_dropped_reply_times_out_and_is_never_resent(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    sim.arm.faults.drop_replies = 1
    rep = pick(bridge)
    assert not rep.ok and rep.steps[-1].name == "pregrasp"
    assert "did not answer" in rep.reason
    sent = [e.payload["message"]["id"] for e in bridge.audit.events(kind="command")]
    assert len(sent) == len(set(sent))  # no command id went out twice
    assert any(e.payload.get("what") == "timeout" for e in bridge.audit.events(kind="fault"))


def test_slow_controller_within_margin_still_completes(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    sim.valve.faults.delay_s = 0.3
    assert pick(bridge).ok
    sim.valve.faults.delay_s = 3.0
    rep = pick(bridge, plan_id="plan-2")
    assert not rep.ok and "valve controller did not answer" in rep.reason


def test_controller_dying_mid_command_stops_the_cycle(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    sim.arm.faults.die_after_s = 0.05
    t0 = time.monotonic()
    rep = pick(bridge)
    took = time.monotonic() - t0
    assert not rep.ok and "arm controller lost" in rep.reason
    assert took < bridge.cell.zenoh.lease_ms / 1000 + 1.0
    assert bridge.alive["arm"] is False
    assert any(
        e.payload.get("what") == "controller lost" for e in bridge.audit.events(kind="fault")
    )


def test_estop_halts_a_cycle(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("rep", pick(bridge)))
    t.start()
    while sim.arm.phase != "moving":
        time.sleep(0.005)
    bridge.estop("operator pressed e-stop")
    t.join(5.0)
    rep = out["rep"]
    assert not rep.ok and "e-stop" in rep.reason
    deadline = time.monotonic() + 2
    while sim.arm.phase != "estop" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sim.arm.phase == "estop"
    q_after = sim.arm.q.copy()
    time.sleep(0.2)
    assert np.allclose(sim.arm.q, q_after)  # it does not move on
    # Motion stays refused until the e-stop is released.
    rep2 = pick(bridge, plan_id="plan-2")
    assert not rep2.ok and "e-stop" in rep2.reason
    bridge.release_estop()
    time.sleep(0.2)
    assert pick(bridge, plan_id="plan-3").ok


def test_duplicates_are_answered_from_the_record(cell_and_bridge) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    session = open_session(bridge.cell.zenoh, "client", identity="bridge")
    try:
        q = (bridge.cell.home_q + 0.1).tolist()
        cmd = ArmCommand(new_id(), "p", "s", "op", "pregrasp", q, 0.3)
        answers = []
        for _ in range(2):
            for reply in session.get(bridge.keys.arm_cmd, payload=cmd.to_json(), timeout=3.0):
                answers.append(decode(reply.ok.payload.to_bytes(), Ack))
        assert [a.ok for a in answers] == [True, True]
        assert [a.duplicate for a in answers] == [False, True]
        # Executed once: moving back home with a new id, the duplicate does not move it again.
        back = ArmCommand(new_id(), "p", "s", "op", "home", bridge.cell.home_q.tolist(), 0.3)
        list(session.get(bridge.keys.arm_cmd, payload=back.to_json(), timeout=3.0))
        list(session.get(bridge.keys.arm_cmd, payload=cmd.to_json(), timeout=3.0))
        assert np.allclose(sim.arm.q, bridge.cell.home_q)
    finally:
        session.close()


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        ("{not json", "not JSON"),
        ('{"v": 7, "type": "arm_cmd", "id": "x"}', "protocol version"),
        (None, "outside"),
    ],
)
def test_bad_commands_get_an_error_reply_and_nothing_moves(cell_and_bridge, payload, match) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell_and_bridge
    if payload is None:  # well formed, but beyond the elbow's joint limit
        q = bridge.cell.home_q.tolist()
        q[2] = 3.5
        payload = ArmCommand(new_id(), "p", "s", "op", "grasp", q, 0.5).to_json()
    session = open_session(bridge.cell.zenoh, "client", identity="bridge")
    try:
        replies = list(session.get(bridge.keys.arm_cmd, payload=payload, timeout=3.0))
        ack = decode(replies[0].ok.payload.to_bytes(), Ack)
        assert not ack.ok and ack.status == "rejected" and match in ack.reason
        assert np.allclose(sim.arm.q, bridge.cell.home_q) and sim.arm.phase == "idle"
    finally:
        session.close()


def test_a_bridge_without_the_right_password_cannot_connect(tmp_path: Path) -> None:
    import shutil

    cell = fast_cell()
    with SimCell(cell, SCENE) as sim:
        good = Bridge(cell, AuditLog(tmp_path / "a.db"), reach=sim.reach)
        assert good.wait_ready(5.0)
        # A copy of the credentials with another password for the bridge.
        wrong = tmp_path / "wrong"
        shutil.copytree(cell.zenoh.credentials_dir, wrong)
        (wrong / "secrets" / "bridge").write_text("not-the-password\n")
        with pytest.raises(BridgeError, match="cannot connect"):
            Bridge(cell.with_zenoh(credentials_dir=str(wrong)), AuditLog(tmp_path / "c.db"))
        (wrong / "secrets" / "bridge").unlink()
        with pytest.raises(BridgeError, match="multicup cell init"):
            Bridge(cell.with_zenoh(credentials_dir=str(wrong)), AuditLog(tmp_path / "b.db"))
        assert pick(good).ok
        good.close()


def test_killed_cell_process_halts_within_the_lease(tmp_path: Path) -> None:
    cell = fast_cell()
    proc = spawn(
        [sys.executable, "-m", "console.cli", "sim-cell", "--endpoint", cell.zenoh.router_endpoint]
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if "credentials" in line:  # a fresh state dir: the cell made them first (stderr)
            line = proc.stdout.readline()
        assert "alive" in line, line
        bridge = Bridge(cell, AuditLog(tmp_path / "audit.db"))
        assert bridge.wait_ready(10.0)
        out = {}
        t = threading.Thread(target=lambda: out.setdefault("rep", pick(bridge)))
        t.start()
        while bridge.arm_state is None or bridge.arm_state.phase != "moving":
            time.sleep(0.005)
        killed = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        t.join(10.0)
        halted = time.monotonic() - killed
        rep = out["rep"]
        assert not rep.ok and "lost" in rep.reason
        assert halted < cell.zenoh.lease_ms / 1000 + 1.0
        bridge.close()
    finally:
        proc.kill()
        proc.wait(5)


def test_audit_cli_lists_and_replays(cell_and_bridge, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from console.cli import main

    _sim, bridge = cell_and_bridge
    assert pick(bridge).ok
    db = str(bridge.audit.path)
    assert main(["audit", "list", "--db", db, "--kind", "approval"]) == 0
    assert capsys.readouterr().out.count("approval") == 1
    assert main(["audit", "replay", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "completed" in out and out.count(" ack ") == 8
    assert main(["audit", "list", "--db", str(tmp_path / "none.db")]) == 2


def test_audit_survives_a_crashed_writer(tmp_path: Path) -> None:
    db = tmp_path / "audit.db"
    code = (
        f"import os, sys; sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})\n"
        "from robot_bridge.audit import AuditLog\n"
        f"log = AuditLog({str(db)!r})\n"
        "for i in range(50): log.append('command', {'i': i}, command_id=str(i))\n"
        "os.kill(os.getpid(), 9)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], timeout=60, check=False)
    assert r.returncode == -9
    rows = AuditLog(db).events(kind="command")
    assert [e.payload["i"] for e in rows] == list(range(50))
    assert json.loads(json.dumps(rows[0].payload)) == {"i": 0}
