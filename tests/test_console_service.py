"""The console planning through the planner service (``--planner zenoh``): the reply becomes
the same result on the same screens as in-process, and every failure is a clear message that
blocks approval. The service tests run over real Zenoh on 127.0.0.1."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bridge_helpers import fast_cell, free_port

from console.screen.explain import ranked_table, stage_table, why_no_multi_text
from console.session.operator_session import LOCAL
from console.session.service_planner import (
    PlannerServiceError,
    ServicePlanner,
    config_overrides,
    result_from_reply,
)
from console.session.worker import PlanJob, plan_in_process
from planner import Gripper, MulticupError, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.errors import BridgeError
from robot_bridge.protocol.frames import decode_frame, frame_from_scene, scene_from_frame
from robot_bridge.service.planner_service import PlannerWorker, contact_rows

GRIPPER = Gripper.load("two_cup")
CONFIG = PlannerConfig(nms=True)


def job_for(scene_name: str, frame: Any = None) -> PlanJob:
    scene = builtin_scene(scene_name)
    return PlanJob(1, scene, GRIPPER, CONFIG, time.perf_counter(), {}, "s", frame, True)


def reply_for(job: PlanJob, **extra: Any) -> dict[str, Any]:
    """What a worker answers for ``job``, planned here."""
    result = plan(job.scene, job.gripper, job.config)
    body = result.to_dict(max_grasps=200)
    contact = contact_rows(result.artifacts, 200)
    if contact is not None:
        body["contact"] = contact
    return {"v": 1, "type": "plan_reply", "ok": True, "worker": "w9", **body, **extra}


def wait_for(cond: Callable[[], Any], timeout: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError("timed out")


@pytest.mark.parametrize("scene_name", ["two_boxes", "sphere"])
def test_a_reply_becomes_the_in_process_result(scene_name: str) -> None:
    job = job_for(scene_name)
    local = plan(job.scene, job.gripper, job.config)
    from console.session.service_planner import local_artifacts

    remote = result_from_reply(reply_for(job), job, local_artifacts(job.scene, job.config))
    assert remote.kind == local.kind and remote.reason == local.reason
    assert (remote.best is None) == (local.best is None)
    if local.best is not None:
        assert remote.best is not None and remote.best.to_dict() == local.best.to_dict()
    assert ranked_table(remote, 0) == ranked_table(local, 0)
    assert why_no_multi_text(remote, job.config) == why_no_multi_text(local, job.config)
    assert [(s.name, s.count_in, s.count_out) for s in remote.trace] == [
        (s.name, s.count_in, s.count_out) for s in local.trace
    ]
    assert stage_table(remote).count("\n") == stage_table(local).count("\n")
    art, want = remote.artifacts, local.artifacts
    assert art.worker == "w9" and art.grid.n_occupied == want.grid.n_occupied
    assert np.array_equal(art.clusters.labels, want.clusters.labels)
    if want.contact is not None:
        assert np.allclose(art.contact.seal, want.contact.seal)


class StubClient:
    """Stands in for PlannerClient: answers from a list, records what was asked."""

    def __init__(self, *answers: dict[str, Any] | Exception) -> None:
        self.answers = list(answers)
        self.asked: list[dict[str, Any]] = []

    def plan(self, **kwargs: Any) -> dict[str, Any]:
        self.asked.append(kwargs)
        a = self.answers.pop(0)
        if isinstance(a, Exception):
            raise a
        return a


def test_service_failures_are_clear_messages() -> None:
    job = job_for("two_boxes")
    refused = {"ok": False, "reason": "gripper: no preset 'x'", "worker": "w2"}
    with pytest.raises(PlannerServiceError, match="worker w2 refused the request: gripper"):
        ServicePlanner(None, "cell1", client=StubClient(refused))(job)
    timeout = BridgeError("planner service: no worker answered request r1 within 2 x 10.0 s")
    with pytest.raises(PlannerServiceError, match=r"no worker answered.*--planner inprocess"):
        ServicePlanner(None, "cell1", client=StubClient(timeout))(job)
    other = reply_for(job)
    other["gripper"] = {**other["gripper"], "digest": "0000"}
    with pytest.raises(PlannerServiceError, match="preset differs"):
        ServicePlanner(None, "cell1", client=StubClient(other))(job)


def test_a_frame_the_worker_missed_is_sent_along() -> None:
    frame = frame_from_scene(builtin_scene("two_boxes"), "cell1")
    job = job_for("two_boxes", frame)
    missed = {"ok": False, "reason": "not seen", "frame_unknown": True, "worker": "w1"}
    client = StubClient(missed, reply_for(job))
    result = ServicePlanner(None, "cell1", client=client)(job)
    assert result.best is not None
    first, second = client.asked
    assert first["frame_id"] == frame.frame_id and "frame" not in first
    assert decode_frame(second["frame"]).frame_id == frame.frame_id
    assert first["config"] == config_overrides(CONFIG) == {"nms": True}


@pytest.fixture
def state(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("MULTICUP_STATE_DIR", str(tmp_path))
    return tmp_path


def service_console(state: Path, **kwargs: Any) -> tuple[Any, Any]:
    """A console on a fresh cell that plans through its planner service; and the cell."""
    from console.app import ConsoleApp

    cell = fast_cell()
    app = ConsoleApp(
        "builtin:two_boxes",
        cell,
        port=free_port(),
        audit_path=state / "audit.db",
        planner="zenoh",
        **kwargs,
    )
    return app, cell


def test_the_service_console_shows_the_in_process_best_grasp_of_a_frame(state: Path) -> None:
    app, cell = service_console(state, live=True, camera_hz=1.0)
    worker = PlannerWorker(cell, "w1")
    try:
        # A plan of a frame the worker received from the camera too (an earlier one may
        # have been sent along, before the worker subscribed).
        v = wait_for(
            lambda: app.view if app.view and worker.frame_bytes(app.view.frame_id) else None
        )
        raw = worker.frame_bytes(v.frame_id)
        # What the in-process console plans for the same frame.
        cost = app.session.reach.joint_cost(app.bridge.current_q())
        scene = scene_from_frame(decode_frame(raw))
        local = plan_in_process(
            PlanJob(1, scene, app.gripper, app.config, 0.0, {"trajectory_cost": cost})
        )
        assert local.best is not None and v.result.best is not None
        assert v.result.best.to_dict() == local.best.to_dict()
        assert ranked_table(v.result, 0) == ranked_table(local, 0)
        assert v.result.artifacts.worker == "w1"
        # The screens: the trace says who planned, the layers are drawn (the panels are
        # written just after the view is stored: wait for them on a loaded machine).
        assert wait_for(lambda: "planner service (worker w1)" in app.panels.md_trace.content)
        assert wait_for(lambda: "on planner worker w1" in app.panels.md_timing.content)
        for layer in ("points", "voxels", "candidates", "selected"):
            assert app.layers.handles[layer], layer
        names = [str(getattr(h, "name", "")) for h in app.layers.handles["selected"]]
        assert any("contact" in n for n in names)
    finally:
        worker.close()
        app.close()


def test_a_dead_service_is_a_clear_message_and_nothing_moves(state: Path) -> None:
    app, cell = service_console(state)
    worker = None
    try:
        # No worker at all: the operator is told what to start, nothing is on screen.
        wait_for(lambda: "planning failed" in app.panels.md_timing.content, 20)
        assert "no planner worker is alive" in app.panels.md_timing.content
        assert app.view is None
        assert app.arbiter.request(LOCAL)
        with pytest.raises(MulticupError, match="refused, the newest plan request failed"):
            app.approve(None)
        # A worker comes up: the next plan is shown.
        worker = PlannerWorker(cell, "w1")
        wait_for(lambda: app.session.worker.planner.client.workers(), 10)
        app.replan()
        wait_for(lambda: app.view, 30)
        assert app.view is not None and app.view.count > 0 and not app.session.plan_error
        # A pick through it: the picked boxes leave the stored scene (the clusters rebuilt
        # here say which pixels are theirs) and the service plans what is left.
        before, picked_from = app.view.plan_id, app.scene
        app.approve(None)
        app.cycle_thread.join(60)
        assert app.last_report is not None and app.last_report.ok, app.last_report.reason
        wait_for(lambda: app.view.plan_id != before, 30)
        assert app.scene is not picked_from
        assert (app.scene.affordance > 0.5).sum() < (picked_from.affordance > 0.5).sum()
        # It dies: the re-plan fails, and the plan still on screen cannot be approved.
        commands, valves = len(app.audit.events(kind="command")), list(app.sim.valve.history)
        assert commands > 0 and valves
        worker.close()
        worker = None
        app.replan()
        wait_for(lambda: app.session.plan_error, 40)
        with pytest.raises(MulticupError, match="newest plan request failed"):
            app.approve(None)
        assert len(app.audit.events(kind="approval")) == 1  # the pick above, no other
        assert len(app.audit.events(kind="command")) == commands
        assert app.sim.valve.history == valves
    finally:
        if worker is not None:
            worker.close()
        app.close()
