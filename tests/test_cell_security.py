"""The cell closed by default (issue #28): every component has its own identity, the router
admits only those and lets each do only what its component does; controllers take no motion
without a bridge. Real Zenoh on 127.0.0.1 with the simulated cell's router."""

from __future__ import annotations

import json
import os
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from bridge_helpers import fast_cell, free_port

from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.cell_config import CellConfig
from robot_bridge.errors import BridgeError
from robot_bridge.network.cell_acl import CLIENTS, acl_cells
from robot_bridge.network.cell_credentials import IDENTITIES, CellCredentials
from robot_bridge.network.liveliness import wait_alive
from robot_bridge.network.zenoh_session import credentials, open_session
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import (
    Ack,
    ArmCommand,
    ArmState,
    EStop,
    ValveCommand,
    decode,
    new_id,
)
from robot_bridge.service.planner_client import PlannerClient
from robot_bridge.sim import SimCell

SCENE = builtin_scene("bin")


@pytest.fixture
def cell(tmp_path: Path) -> Iterator[tuple[SimCell, Bridge]]:
    cfg = fast_cell()
    sim = SimCell(cfg, SCENE)
    sim.valve.settle_s = 0.0
    bridge = Bridge(cfg, AuditLog(tmp_path / "audit.db"), reach=sim.reach)
    assert bridge.wait_ready(5.0)
    yield sim, bridge
    bridge.close()
    sim.close()


def wait_for(cond: Callable[[], Any], timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def raw_session(cfg: CellConfig, mode: str, user: str = "", password: str = "") -> Any:
    """A session as a third party would open it, bypassing ``open_session``'s checks."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([cfg.zenoh.router_endpoint]))
    c.insert_json5("listen/endpoints", "[]")
    if user:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(c)


def move(cfg: CellConfig, dq: float = 0.1) -> ArmCommand:
    return ArmCommand(new_id(), "p", "s", "op", "pregrasp", (cfg.home_q + dq).tolist(), 0.2)


def acks(session: Any, key: str, payload: str, timeout: float = 2.0) -> list[Ack]:
    return [
        decode(r.ok.payload.to_bytes(), Ack)
        for r in session.get(key, payload=payload, timeout=timeout)
        if r.ok is not None
    ]


def test_cell_init_writes_private_files_and_is_idempotent(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from console.cli import main

    d = tmp_path / "creds"
    assert main(["cell", "init", "--dir", str(d)]) == 0
    creds = CellCredentials(d)
    assert creds.complete()
    for p in d.rglob("*"):
        want = 0o700 if p.is_dir() else 0o600
        assert stat.S_IMODE(p.stat().st_mode) == want, p
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    first = {p: p.read_bytes() for p in creds.files()}
    passwords = [creds.secret(i) for i in IDENTITIES]
    assert len(set(passwords)) == len(IDENTITIES) and min(map(len, passwords)) >= 40
    lines = creds.dictionary_path.read_text().splitlines()
    assert lines == [f"{i}:{creds.secret(i)}" for i in IDENTITIES]
    acl = creds.acl()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert acl_cells(acl) == {"cell1"}
    capsys.readouterr()
    # Again: nothing changes.
    assert main(["cell", "init", "--dir", str(d)]) == 0
    assert "wrote nothing" in capsys.readouterr().out
    assert {p: p.read_bytes() for p in creds.files()} == first
    # Another cell on the same router: the ACL grows, the passwords stay.
    assert main(["cell", "init", "--dir", str(d), "--cells", "cell2"]) == 0
    assert creds.cells() == {"cell1", "cell2"}
    assert [creds.secret(i) for i in IDENTITIES] == passwords
    # --force: every password is new.
    assert main(["cell", "init", "--dir", str(d), "--force"]) == 0
    assert all(creds.secret(i) != p for i, p in zip(IDENTITIES, passwords, strict=True))
    assert creds.cells() == {"cell1"}


def test_the_simulated_cell_makes_missing_credentials_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("MULTICUP_STATE_DIR", str(tmp_path))
    cfg = fast_cell()
    creds = credentials(cfg.zenoh)
    assert creds.root == tmp_path / "cells" / "cell1" and not creds.complete()
    with pytest.raises(BridgeError, match="multicup cell init"):
        open_session(cfg.zenoh, "client", identity="bridge")
    capsys.readouterr()
    with SimCell(cfg, SCENE):
        err = capsys.readouterr().err
        assert "made the Zenoh credentials" in err and str(creds.root) in err
    with SimCell(cfg.with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_port()}"), SCENE):
        assert "credentials" not in capsys.readouterr().err
    secret = creds.secret_path("bridge")
    os.chmod(secret, 0o644)
    with pytest.raises(BridgeError, match="chmod 600"):
        open_session(cfg.zenoh, "client", identity="bridge")
    os.chmod(secret, 0o600)
    with pytest.raises(BridgeError, match="no identity"):
        open_session(cfg.zenoh, "client")
    with pytest.raises(BridgeError, match="unknown"):
        open_session(cfg.zenoh, "client", identity="root")


def test_the_credentials_folder_comes_from_the_cell_config(tmp_path: Path) -> None:
    from planner.tomlio import read_toml
    from robot_bridge.errors import CellConfigError
    from static import static_path

    d = read_toml(static_path("cells", "default.toml"), "cell config")
    toml = tmp_path / "mine.toml"
    toml.write_text("")  # where the config came from (its content is the dict below)
    cfg = CellConfig.from_dict({**d, "zenoh": {"credentials_dir": "creds"}}, str(toml))
    assert cfg.zenoh.credentials_dir == str(tmp_path / "creds")  # beside the config file
    assert CellConfig.from_dict(d).zenoh.credentials_dir.endswith("/cells/cell1")
    with pytest.raises(CellConfigError, match=r"zenoh\.user: no longer read"):
        CellConfig.from_dict({**d, "zenoh": {"user": "bridge", "password": "x"}})


def test_open_session_refuses_peer_mode() -> None:
    cfg = fast_cell()
    with pytest.raises(BridgeError, match="mode 'peer': refused, expected 'client'"):
        open_session(cfg.zenoh, "peer", identity="arm")  # type: ignore[arg-type]
    with pytest.raises(BridgeError, match="mode 'peer': refused"):
        open_session(cfg.zenoh, "client", {"mode": "peer"}, identity="arm")


def test_without_credentials_nothing_connects_or_moves(cell) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    cfg = sim.cell
    with pytest.raises(zenoh.ZError):
        raw_session(cfg, "client")
    with pytest.raises(zenoh.ZError):
        raw_session(cfg, "client", "arm", "not-the-password")
    # A peer opens on its own (it keeps trying in the background); the router refuses it.
    peer = raw_session(cfg, "peer")
    try:
        time.sleep(0.5)
        assert peer.info.transports() == []
        assert acks(peer, bridge.keys.arm_cmd, move(cfg).to_json(), 1.0) == []
    finally:
        peer.close()
    assert np.allclose(sim.arm.q, cfg.home_q) and sim.arm.phase == "idle"


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_the_camera_cannot_command_the_arm_or_the_valves(cell, mode: str, capsys) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    cfg = sim.cell
    creds = credentials(cfg.zenoh)
    cam = raw_session(cfg, mode, "camera", creds.secret("camera"))
    try:
        time.sleep(0.3)
        assert cam.info.transports(), "the camera's credentials were refused"
        assert ("peer-mode session" in capsys.readouterr().err) == (mode == "peer")
        arm = move(cfg)
        valve = ValveCommand(new_id(), "p", "s", "op", {"0": "on"})
        # No answer at all: the router does not pass the query to the controllers.
        assert acks(cam, bridge.keys.arm_cmd, arm.to_json()) == []
        assert acks(cam, bridge.keys.valve_cmd, valve.to_json()) == []
    finally:
        cam.close()
    assert sim.arm.server.record.get(arm.id) is None
    assert sim.valve.server.record.get(valve.id) is None
    assert np.allclose(sim.arm.q, cfg.home_q) and sim.valve.history == []
    # The bridge's identity does get answers (the same commands, new ids).
    (ack,) = acks(bridge.session, bridge.keys.arm_cmd, move(cfg).to_json())
    assert ack.ok, ack.reason


def test_forged_states_and_frame_notes_are_not_delivered(cell) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    cfg = sim.cell
    keys = bridge.keys
    states: list[ArmState] = []
    bridge.listeners.append(lambda what, d: states.append(d) if what == "arm_state" else None)
    forged = ArmState([2.5] * 6, "idle", None)
    cam = open_session(cfg.zenoh, "client", identity="camera")
    planner = open_session(cfg.zenoh, "client", identity="planner")
    try:
        time.sleep(0.3)

        def note(fid: str) -> str:
            return json.dumps({"v": 1, "type": "frame_info", "frame_id": fid, "ts": time.time()})

        for _ in range(5):
            cam.put(keys.arm_state, forged.to_json())
            planner.put(keys.camera_info, note("forged"))
            time.sleep(0.05)
        # The camera's own notes do arrive, and a forged one after them changes nothing.
        end = time.monotonic() + 3.0
        while bridge.latest_frame_id != "genuine" and time.monotonic() < end:
            cam.put(keys.camera_info, note("genuine"))
            time.sleep(0.05)
        assert bridge.latest_frame_id == "genuine"
        planner.put(keys.camera_info, note("forged"))
        time.sleep(0.3)
        assert bridge.latest_frame_id == "genuine"
    finally:
        cam.close()
        planner.close()
    assert states, "the arm's own states reach the bridge"
    assert not any(np.allclose(s.q, forged.q) for s in states)
    assert not np.allclose(sim.valve.q, forged.q)


def test_only_planner_workers_serve_plan_requests(cell) -> None:  # type: ignore[no-untyped-def]
    sim, _bridge = cell
    cfg = sim.cell
    keys = Keys(cfg.name)
    console = open_session(cfg.zenoh, "client", identity="console")
    fake = open_session(cfg.zenoh, "client", identity="camera")
    real = open_session(cfg.zenoh, "client", identity="planner")
    try:
        # Held in a list: an undeclared handle goes when Python collects it.
        held = [
            fake.declare_queryable(keys.planner_plan, lambda q: q.reply(q.key_expr, "forged")),
            fake.declare_queryable(f"{keys.planner_plan}/evil", lambda q: q.reply(q.key_expr, "")),
            fake.liveliness().declare_token(keys.alive_planner("evil")),
        ]
        time.sleep(0.3)
        client = PlannerClient(console, cfg.name)
        assert client.workers() == []
        for key in (keys.planner_plan, f"{keys.planner_plan}/evil"):
            assert [r for r in console.get(key, payload="{}", timeout=1.0) if r.ok] == []
        held += [
            real.declare_queryable(keys.planner_plan, lambda q: q.reply(q.key_expr, "genuine")),
            real.liveliness().declare_token(keys.alive_planner("w1")),
        ]
        assert wait_for(lambda: client.workers() == ["w1"])
        got = [r.ok.payload.to_string() for r in console.get(keys.planner_plan, timeout=2.0)]
        assert got == ["genuine"]
    finally:
        for s in (console, fake, real):
            s.close()


def test_anyone_triggers_the_estop_and_only_the_bridge_releases_it(cell) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    cfg = sim.cell
    keys = bridge.keys
    for pub in (bridge.estop_pub, bridge.release_pub):
        assert pub.priority == zenoh.Priority.REAL_TIME
        assert pub.congestion_control == zenoh.CongestionControl.BLOCK
    sessions = {who: open_session(cfg.zenoh, "client", identity=who) for who in CLIENTS}
    try:
        time.sleep(0.3)
        for who, s in sessions.items():
            s.put(keys.estop, EStop(True, who, "test").to_json())
            assert wait_for(lambda: sim.arm.estopped and bridge.estopped), who
            bridge.release_estop()
            assert wait_for(lambda: not sim.arm.estopped), who
        cam = sessions["camera"]
        cam.put(keys.estop, EStop(True, "camera", "test").to_json())
        assert wait_for(lambda: sim.arm.estopped and bridge.estopped)
        # A release from the camera: ignored on the trigger key, refused on the release key.
        ignored = sim.arm.ignored_releases
        cam.put(keys.estop, EStop(False, "camera", "release").to_json())
        assert wait_for(lambda: sim.arm.ignored_releases > ignored)
        cam.put(keys.estop_release, EStop(False, "camera", "release").to_json())
        time.sleep(0.3)
        assert sim.arm.estopped and bridge.estopped
        (ack,) = acks(bridge.session, keys.arm_cmd, move(cfg).to_json())
        assert not ack.ok and "e-stop" in ack.reason
        bridge.release_estop()
        assert wait_for(lambda: not sim.arm.estopped and not bridge.estopped)
    finally:
        for s in sessions.values():
            s.close()


def test_controllers_refuse_motion_while_no_bridge_token_is_alive() -> None:
    cfg = fast_cell()
    keys = Keys(cfg.name)
    with SimCell(cfg, SCENE) as sim:
        sim.valve.settle_s = 0.0
        s = open_session(cfg.zenoh, "client", identity="bridge")  # the identity, no token
        try:
            assert wait_alive(s, keys)
            (ack,) = acks(s, keys.arm_cmd, move(cfg).to_json())
            assert not ack.ok and ack.status == "rejected" and "no bridge is alive" in ack.reason
            on = ValveCommand(new_id(), "p", "s", "op", {"0": "on"})
            (ack,) = acks(s, keys.valve_cmd, on.to_json())
            assert not ack.ok and "switching cups on refused" in ack.reason
            report = ValveCommand(new_id(), "p", "s", "op", {})
            stop = ArmCommand(new_id(), "p", "s", "op", "stop", cfg.home_q.tolist(), 0.1)
            assert acks(s, keys.valve_cmd, report.to_json())[0].ok
            assert acks(s, keys.arm_cmd, stop.to_json())[0].ok
            assert np.allclose(sim.arm.q, cfg.home_q) and sim.valve.history == []
            # A token of the bridge's name from another identity is refused by the router.
            cam = open_session(cfg.zenoh, "client", identity="camera")
            forged = cam.liveliness().declare_token(keys.alive("bridge"))
            time.sleep(0.3)
            (ack,) = acks(s, keys.arm_cmd, move(cfg).to_json())
            assert not ack.ok and "no bridge is alive" in ack.reason
            forged.undeclare()
            cam.close()
            # A bridge that has just come up is asked for, not missed.
            token = s.liveliness().declare_token(keys.alive("bridge"))
            (ack,) = acks(s, keys.arm_cmd, move(cfg).to_json())
            assert ack.ok, ack.reason
            token.undeclare()
            assert wait_for(lambda: not sim.arm.bridge_alive)
            (ack,) = acks(s, keys.arm_cmd, move(cfg, 0.0).to_json())
            assert not ack.ok and "no bridge is alive" in ack.reason
            assert np.allclose(sim.arm.q, cfg.home_q + 0.1)
        finally:
            s.close()
