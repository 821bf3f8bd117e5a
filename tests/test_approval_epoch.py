"""Approvals by scene epoch (issue 31) on loopback with the simulated camera: a plan stays
approvable for seconds of a streaming camera, but not from before a pick, not from a dead
camera past the age limit, not of a frame with the arm in view, not once the bin changed
under the cups."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import pytest
from bridge_helpers import fast_cell

from planner import Gripper, PlannerConfig, Scene, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.errors import ApprovalError
from robot_bridge.sim import SimCell

SCENE = builtin_scene("two_boxes")
GRASP = plan(SCENE, Gripper.load("two_cup"), PlannerConfig()).best


@contextmanager
def cell_and_bridge(
    tmp_path: Path, camera_hz: float, **approval: float
) -> Iterator[tuple[SimCell, Bridge]]:
    cell = fast_cell()
    cell = replace(cell, approval=replace(cell.approval, **approval))
    sim = SimCell(cell, SCENE, camera_hz=camera_hz)
    bridge = Bridge(cell, AuditLog(tmp_path / "audit.db"), reach=sim.reach)
    try:
        assert bridge.wait_ready(5.0)
        end = time.monotonic() + 5
        while bridge.arm_state is None and time.monotonic() < end:
            time.sleep(0.02)
        yield sim, bridge
    finally:
        bridge.close()
        sim.close()


def frame_after(sim: SimCell, bridge: Bridge, after: float, publish: bool = False) -> str:
    """A frame the bridge holds with its pixels, captured after ``after`` (Unix seconds);
    ``publish``: the test publishes it (a camera too slow to wait for)."""
    end = time.monotonic() + 10
    while time.monotonic() < end:
        fid = bridge.latest_frame_id
        note = bridge.scene_watch.frame(fid) if fid else None
        if note is not None and note.ts > after and note.depth is not None:
            return fid
        if publish:
            sim.camera.publish_now()
        time.sleep(0.1 if publish else 0.02)
    raise AssertionError("no frame reached the bridge")


@pytest.mark.parametrize("hz", [10.0, 30.0])
def test_a_streaming_camera_leaves_seconds_to_approve(tmp_path: Path, hz: float) -> None:
    assert GRASP is not None
    with cell_and_bridge(tmp_path, hz) as (sim, bridge):
        fid = frame_after(sim, bridge, time.time())
        published = sim.camera.published
        time.sleep(2.5)
        assert sim.camera.published - published >= 2 * hz  # the stream went on meanwhile
        assert bridge.latest_frame_id != fid
        assert bridge.approvability(fid, GRASP) == ""
        aid = bridge.approve(GRASP, "p1", "s", "op", frame_id=fid)
        rec = bridge.audit.events(kind="approval", command_id=aid)[0]
        assert (
            rec.payload["frame_id"] == fid and rec.payload["scene_epoch"] < rec.payload["frame_ts"]
        )


def test_a_plan_from_before_a_pick_is_refused(tmp_path: Path) -> None:
    assert GRASP is not None
    with cell_and_bridge(tmp_path, 10.0) as (sim, bridge):
        fid = frame_after(sim, bridge, time.time())
        aid = bridge.approve(GRASP, "p1", "s", "op", frame_id=fid)
        report = bridge.execute(aid, GRASP, "p1", "s", "op")
        assert report.ok, report.reason
        with pytest.raises(ApprovalError, match="before the last pick's place"):
            bridge.approve(GRASP, "p2", "s", "op", frame_id=fid)
        faults = [e.payload.get("reason", "") for e in bridge.audit.events(kind="fault")]
        assert any(fid in r and "plan again" in r for r in faults)
        epochs = [
            e for e in bridge.audit.events(kind="state") if e.payload.get("what") == "scene epoch"
        ]
        assert epochs[-1].payload["cause"] == "the last pick's place"
        # A frame of the bin after the pick, with the arm at home, is approvable again.
        fresh = frame_after(sim, bridge, epochs[-1].payload["ts"])
        assert bridge.approve(GRASP, "p3", "s", "op", frame_id=fresh)


def test_a_dead_cameras_plan_goes_stale_after_the_age_limit(tmp_path: Path) -> None:
    assert GRASP is not None
    # The camera's own loop publishes once at its start, then every 1000 s: dead after that.
    with cell_and_bridge(tmp_path, 0.001, max_frame_age_s=1.0) as (sim, bridge):
        fid = frame_after(sim, bridge, time.time(), publish=True)
        assert bridge.approvability(fid, GRASP) == ""
        time.sleep(1.2)
        assert bridge.latest_frame_id == fid  # still the newest, but too old
        with pytest.raises(ApprovalError, match=r"beyond the 1\.0 s limit"):
            bridge.approve(GRASP, "p1", "s", "op", frame_id=fid)


def test_a_frame_with_the_arm_over_the_bin_is_not_approvable(tmp_path: Path) -> None:
    assert GRASP is not None
    with cell_and_bridge(tmp_path, 0.001) as (sim, bridge):
        frame_after(sim, bridge, time.time(), publish=True)
        seen: dict[str, str] = {}

        def at_step(name: str) -> None:
            if name == "valves on":  # the arm waits at the pregrasp, over the tote
                time.sleep(0.3)
                fid = frame_after(sim, bridge, time.time(), publish=True)
                seen[fid] = bridge.approvability(fid, GRASP)

        aid = bridge.approve(GRASP, "p1", "s", "op")
        report = bridge.execute(aid, GRASP, "p1", "s", "op", on_step_start=at_step)
        assert report.ok, report.reason
        (why,) = seen.values()
        assert "while the arm was in the camera's view" in why and "over the tote" in why, why


def test_the_depth_check_refuses_when_the_bin_changed_under_the_cups(tmp_path: Path) -> None:
    assert GRASP is not None
    with cell_and_bridge(tmp_path, 10.0) as (sim, bridge):
        fid = frame_after(sim, bridge, time.time())
        assert bridge.approvability(fid, GRASP) == ""
        # Something 2 cm taller now lies everywhere under the cups (no pick, no epoch).
        raised = Scene.from_arrays(SCENE.depth - 0.02, SCENE.K, SCENE.affordance, name="raised")
        changed_at = time.time()
        sim.set_scene(raised)
        frame_after(sim, bridge, changed_at + 0.2)
        why = bridge.approvability(fid, GRASP)
        assert "the bin changed under the grasp" in why and "20.0 mm" in why, why
        with pytest.raises(ApprovalError, match="changed under the grasp"):
            bridge.approve(GRASP, "p1", "s", "op", frame_id=fid)


def test_an_estop_during_a_cycle_makes_older_plans_stale(tmp_path: Path) -> None:
    assert GRASP is not None
    with cell_and_bridge(tmp_path, 10.0) as (sim, bridge):
        fid = frame_after(sim, bridge, time.time())

        def at_step(name: str) -> None:
            if name == "approach":
                bridge.estop("test", source="op")

        aid = bridge.approve(GRASP, "p1", "s", "op", frame_id=fid)
        report = bridge.execute(aid, GRASP, "p1", "s", "op", on_step_start=at_step)
        assert not report.ok and "e-stop" in report.reason
        causes = [
            e.payload["cause"]
            for e in bridge.audit.events(kind="state")
            if e.payload.get("what") == "scene epoch"
        ]
        assert causes[0] == "an e-stop during a cycle" and causes[-1].startswith("the stopped pick")
        with pytest.raises(ApprovalError, match="before the stopped pick"):
            bridge.approve(GRASP, "p2", "s", "op", frame_id=fid)
        bridge.release_estop("op")
