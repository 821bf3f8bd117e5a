"""Depth frames, the camera stream and the planner service over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import fast_cell

from planner import Gripper, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.network.zenoh_session import open_session
from robot_bridge.protocol.frames import (
    DepthFrame,
    FrameError,
    decode_frame,
    encode_frame,
    frame_from_scene,
    scene_from_frame,
)
from robot_bridge.service.planner_service import PlannerClient, PlannerWorker
from robot_bridge.sim import SimCell

SCENE = builtin_scene("two_boxes")


def test_frame_round_trip_keeps_depth_to_a_tenth_of_a_millimetre() -> None:
    f = frame_from_scene(SCENE, "cell1")
    raw = encode_frame(f)
    assert len(raw) < SCENE.depth.size * 3.2  # uint16 depth + uint8 affordance + header
    g = decode_frame(raw)
    assert g.frame_id == f.frame_id and g.cell == "cell1"
    assert np.max(np.abs(g.depth - SCENE.depth)) <= 0.5e-4 + 1e-7
    assert g.affordance is not None and np.max(np.abs(g.affordance - SCENE.affordance)) <= 0.5 / 255
    assert np.allclose(g.K, SCENE.K)
    exact = decode_frame(encode_frame(f, depth_scale=0))
    assert np.array_equal(exact.depth, SCENE.depth.astype(np.float32))


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda b: b"XXXX" + b[4:], "magic"),
        (lambda b: b[:4] + struct.pack("<I", 10**6) + b[8:], "header"),
        (lambda b: b[: len(b) // 2], "bytes expected"),
        (lambda b: b[:8] + b"{" * 20 + b[28:], "JSON"),
    ],
)
def test_malformed_frames_are_refused(mutate, match: str) -> None:  # type: ignore[no-untyped-def]
    raw = encode_frame(frame_from_scene(SCENE))
    with pytest.raises(FrameError, match=match):
        decode_frame(mutate(raw))


def test_negative_depth_is_refused() -> None:
    bad = DepthFrame("f", time.time(), -np.ones((4, 4), np.float32), SCENE.K)
    with pytest.raises(FrameError, match="negative"):
        decode_frame(encode_frame(bad, depth_scale=0))


@pytest.fixture
def cell_with_camera(tmp_path: Path, monkeypatch):  # type: ignore[no-untyped-def]
    monkeypatch.setenv("MULTICUP_STATE_DIR", str(tmp_path))
    cell = fast_cell()
    sim = SimCell(cell, SCENE, camera_hz=5.0)
    session = open_session(cell.zenoh, "client", identity="console")
    workers: list[PlannerWorker] = []
    yield cell, sim, session, workers
    for w in workers:
        w.close()
    session.close()
    sim.close()


def wait_frame(worker: PlannerWorker, timeout: float = 5.0) -> str:
    end = time.monotonic() + timeout
    while not worker.latest_frame_id and time.monotonic() < end:
        time.sleep(0.02)
    assert worker.latest_frame_id, "no frame reached the worker"
    return worker.latest_frame_id


def one_worker(cell_with_camera) -> tuple[PlannerWorker, PlannerClient, str]:  # type: ignore[no-untyped-def]
    """Worker w1 on the cell, once it has a frame; a client; the newest frame id."""
    cell, _sim, session, workers = cell_with_camera
    w = PlannerWorker(cell, "w1")
    workers.append(w)
    return w, PlannerClient(session, cell.name), wait_frame(w)


def test_a_published_frame_is_planned_like_in_process(cell_with_camera) -> None:  # type: ignore[no-untyped-def]
    w, client, fid = one_worker(cell_with_camera)
    assert client.workers() == ["w1"]
    reply = client.plan(frame_id=fid, gripper="two_cup", config={"nms": True}, timeout=20.0)
    assert reply["ok"], reply["reason"]
    assert reply["type"] == "plan_reply" and reply["frame_id"] == fid and reply["worker"] == "w1"
    # The same frame, decoded the same way, planned in this process: the same answer.
    frame = decode_frame(w.frame_bytes(fid))
    local = plan(scene_from_frame(frame), Gripper.load("two_cup"), PlannerConfig(nms=True))
    want = local.to_dict()
    assert reply["best"] == want["best"] and reply["grasps"] == want["grasps"]
    assert [s["name"] for s in reply["trace"]] == [s["name"] for s in want["trace"]]
    json.dumps(reply, allow_nan=False)


def test_a_repeated_request_id_is_answered_from_the_record(cell_with_camera) -> None:  # type: ignore[no-untyped-def]
    w, client, _fid = one_worker(cell_with_camera)
    a = client.plan(request_id="req-1", timeout=20.0)
    b = client.plan(request_id="req-1", timeout=20.0)
    assert a["ok"] and b["ok"] and not a["duplicate"] and b["duplicate"]
    assert a["best"] == b["best"] and w.planned == ["req-1"]


def test_bad_requests_get_a_clear_rejection(cell_with_camera) -> None:  # type: ignore[no-untyped-def]
    cell, _sim, session, _workers = cell_with_camera
    w, client, _fid = one_worker(cell_with_camera)
    r = client.plan(gripper="no_such_gripper", timeout=10.0)
    assert not r["ok"] and "no_such_gripper" in r["reason"]
    r = client.plan(config={"voxel_size": -1.0}, timeout=10.0)
    assert not r["ok"] and "voxel_size" in r["reason"]
    r = client.plan(frame_id="never-published", timeout=10.0)
    assert not r["ok"] and "not seen" in r["reason"]
    r = client.plan(frame=b"MCF1garbage", timeout=10.0)
    assert not r["ok"] and "frame" in r["reason"]
    for payload in ('{"v": true, "type": "plan_request", "id": "x"}', "[[[", "{}"):
        (rep,) = list(session.get(cell_keys(cell), payload=payload, timeout=5.0))
        body = json.loads(rep.ok.payload.to_bytes())
        assert body["ok"] is False and body["reason"]
    # A rejected id repeated gets the same rejection, from the record.
    again = client.plan(request_id=w.planned[0], gripper="no_such_gripper", timeout=10.0)
    assert again["duplicate"] and not again["ok"] and "no_such_gripper" in again["reason"]


def test_a_named_frame_is_held_for_its_request_while_it_waits(
    cell_with_camera, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    """A request queued behind others is planned on the frame it named even when that frame
    has left the worker's last frames before its turn (the frame is pinned on arrival)."""
    import robot_bridge.service.planner_service as service

    cell, _sim, _session, _workers = cell_with_camera
    w, _client, fid = one_worker(cell_with_camera)
    raw = json.dumps(
        {"v": 1, "type": "plan_request", "id": "pin-1", "frame_id": fid, "gripper": "two_cup"}
    ).encode()
    pinned = w.pinned_frame(raw, cell.name)
    assert pinned is not None and pinned == w.frame_bytes(fid, cell.name)
    monkeypatch.setattr(service, "FRAMES_KEPT", 1)
    end = time.monotonic() + 10.0
    while w.frame_bytes(fid, cell.name) is not None and time.monotonic() < end:
        time.sleep(0.05)
    assert w.frame_bytes(fid, cell.name) is None, "the camera did not move on"
    late = json.loads(w.answer_json(raw, None, cell.name, pinned))
    assert late["ok"], late["reason"]
    assert late["frame_id"] == fid
    unpinned = raw.replace(b"pin-1", b"pin-2")
    refused = json.loads(w.answer_json(unpinned, None, cell.name))
    assert not refused["ok"] and refused.get("frame_unknown") and "not seen" in refused["reason"]
    assert w.pinned_frame(b"[[[", cell.name) is None
    assert w.pinned_frame(raw.replace(fid.encode(), b"latest"), cell.name) is None


def test_a_request_that_overtakes_its_frame_waits_for_it(cell_with_camera) -> None:  # type: ignore[no-untyped-def]
    """The camera's small frame notice can reach a client, and its request the worker, before
    the large frame does: the worker waits briefly for a frame it has not seen; a frame it has
    already let go is refused at once."""
    import threading

    from robot_bridge.protocol.keys import Keys

    cell, _sim, _session, _workers = cell_with_camera
    w, _client, first = one_worker(cell_with_camera)
    camera = open_session(cell.zenoh, "client", identity="camera")  # only it may publish frames
    time.sleep(0.3)  # until it has heard of the worker's subscription
    got: list[bytes | None] = []
    waiter = threading.Thread(target=lambda: got.append(w._arriving(cell.name, "late-frame")))
    waiter.start()
    time.sleep(0.1)
    raw = encode_frame(frame_from_scene(SCENE, cell.name, "late-frame"))
    camera.put(Keys(cell.name).camera_depth, raw)
    waiter.join(5.0)
    camera.close()
    assert got == [raw]
    # Once the camera has moved on past the worker's last frames, the first one is gone.
    end = time.monotonic() + 10.0
    while w.frame_bytes(first, cell.name) is not None and time.monotonic() < end:
        time.sleep(0.05)
    t0 = time.monotonic()
    assert w._arriving(cell.name, first) is None
    assert time.monotonic() - t0 < 0.2


def cell_keys(cell) -> str:  # type: ignore[no-untyped-def]
    return f"multicup/{cell.name}/planner/plan"


def test_a_killed_workers_request_completes_on_another(cell_with_camera) -> None:  # type: ignore[no-untyped-def]
    cell, _sim, session, workers = cell_with_camera
    w1 = PlannerWorker(cell, "w1")
    w2 = PlannerWorker(cell, "w2")
    workers += [w1, w2]
    wait_frame(w1)
    wait_frame(w2)
    # w1 claimed the request and died before answering (its claim is in the shared record).
    assert w1.record.claim("req-k", "w1")[0] == "new"
    w1.close()
    workers.remove(w1)
    client = PlannerClient(session, cell.name)
    t0 = time.monotonic()
    r = client.plan(request_id="req-k", timeout=10.0, retries=2)
    assert r["ok"] and r["worker"] == "w2" and w2.planned == ["req-k"]
    assert time.monotonic() - t0 < 10.0


def test_the_camera_shows_the_bin_after_objects_leave(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("MULTICUP_STATE_DIR", str(tmp_path))
    cell = fast_cell()
    emptied = builtin_scene("sphere")
    with SimCell(cell, SCENE, camera_hz=20.0, rerender=lambda ids: emptied) as sim:
        sim._released([1], cell.home_q)  # let go over the tote: nothing leaves
        assert sim.scene is SCENE and sim.picked == []
        sim._released([1], cell.place_q)
        end = time.monotonic() + 5
        while sim.scene is not emptied and time.monotonic() < end:
            time.sleep(0.01)
        assert sim.scene is emptied and sim.picked == [1]
        w = PlannerWorker(cell, "w1")
        try:
            fid = wait_frame(w)
            assert np.allclose(decode_frame(w.frame_bytes(fid)).depth, emptied.depth, atol=1e-4)
        finally:
            w.close()


def test_an_approval_names_a_frame_the_bridge_has_seen(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from robot_bridge.audit import AuditLog
    from robot_bridge.bridge import Bridge
    from robot_bridge.errors import ApprovalError

    monkeypatch.setenv("MULTICUP_STATE_DIR", str(tmp_path))
    cell = fast_cell()
    scene = builtin_scene("bin")
    grasp = plan(scene, Gripper.load("two_cup"), PlannerConfig()).best
    assert grasp is not None
    # The camera's own loop publishes once at start, then every 1000 s: only the frames this
    # test publishes follow (at 0.2 Hz one could land between publish_now and approve).
    with SimCell(cell, scene, camera_hz=0.001) as sim:
        bridge = Bridge(cell, AuditLog(tmp_path / "audit.db"), reach=sim.reach)
        try:

            def seen(frame_id: str) -> None:
                end = time.monotonic() + 10
                while bridge.latest_frame_id != frame_id and time.monotonic() < end:
                    time.sleep(0.01)
                assert bridge.latest_frame_id == frame_id

            # A frame is approvable only with the arm's state from before its capture.
            assert bridge.wait_ready(5.0)
            end = time.monotonic() + 5
            while bridge.arm_state is None and time.monotonic() < end:
                time.sleep(0.02)
            # The bridge's frame subscription reaches the router a moment after it starts:
            # publish until it sees a frame (one sent before is lost for it, as for any
            # subscriber that joins late).
            end = time.monotonic() + 10
            first = sim.camera.publish_now()
            while bridge.latest_frame_id != first and time.monotonic() < end:
                time.sleep(0.2)
                if bridge.latest_frame_id != first:
                    first = sim.camera.publish_now()
            seen(first)
            assert bridge.approve(grasp, "p1", "s", "op", frame_id=first)
            # A newer frame of the unchanged bin leaves the older plan approvable (issue 31);
            # a frame the bridge never saw is refused.
            newer = sim.camera.publish_now()
            seen(newer)
            assert bridge.approve(grasp, "p2", "s", "op", frame_id=first)
            with pytest.raises(ApprovalError, match="not one the bridge has seen"):
                bridge.approve(grasp, "p3", "s", "op", frame_id="never-published")
            reasons = [e.payload["reason"] for e in bridge.audit.events(kind="fault")]
            assert any("never-published" in r for r in reasons)
            assert bridge.approve(grasp, "p4", "s", "op", frame_id=newer)
        finally:
            bridge.close()
