"""Console logic without a browser: control, the planner worker, the explanations, and the
app's approval path against a real simulated cell."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import fast_cell, free_port

from console.control import ControlArbiter, ControlError
from console.explain import ranked_table, stage_table, why_no_multi
from console.worker import PlanWorker
from planner import Gripper, PlannerConfig, plan
from planner.scenes import builtin_scene
from planner.scenes.editing import remove_picked


def test_control_is_held_by_one_browser() -> None:
    a = ControlArbiter()
    assert a.request(1) and a.holds(1)
    assert not a.request(2) and a.state.waiting == (2,)
    with pytest.raises(ControlError, match="browser 1 holds control"):
        a.check(2, "approve")
    a.check(1, "approve")
    assert a.release(2) == 1  # only the holder can hand over
    assert a.release(1) == 2 and a.holds(2)
    assert a.disconnect(2) is None and a.state.holder is None
    with pytest.raises(ControlError, match="nobody holds control"):
        a.check(1, "approve")


def test_worker_drops_superseded_requests() -> None:
    scene = builtin_scene("two_boxes")
    g = Gripper.load("two_cup")
    done: list[int] = []
    ev = threading.Event()

    def on_done(job, result, error, ms):  # type: ignore[no-untyped-def]
        assert error is None and result is not None and ms > 0
        done.append(job.seq)
        ev.set()

    w = PlanWorker(on_done)
    try:
        seqs = [w.submit(scene, g, PlannerConfig()) for _ in range(5)]
        deadline = time.monotonic() + 30
        while (not done or done[-1] != seqs[-1]) and time.monotonic() < deadline:
            ev.wait(0.1)
            ev.clear()
        assert done[-1] == seqs[-1]
        assert len(done) < 5 and w.superseded >= 1  # older requests were never drawn
    finally:
        w.close()


def test_explanations_name_the_stage() -> None:
    g = Gripper.load("two_cup")
    cfg = PlannerConfig()
    sphere = plan(builtin_scene("sphere"), g, cfg)
    text = why_no_multi(sphere, cfg)
    assert "normal check" in text and "single cup" in text
    assert "| normal check |" in stage_table(sphere)
    boxes = plan(builtin_scene("two_boxes"), g, cfg)
    assert why_no_multi(boxes, cfg) == ""
    table = ranked_table(boxes, 0)
    assert "**1**" in table and "| multi | 2 |" in table
    empty = plan(builtin_scene("two_boxes").with_affordance(np.zeros((480, 640), np.float32)), g)
    assert "points" in why_no_multi(empty, cfg) and ranked_table(empty, 0) == "_no grasps_"


def test_remove_picked_takes_the_objects_out() -> None:
    scene = builtin_scene("two_boxes")
    r = plan(scene, Gripper.load("two_cup"))
    after = remove_picked(scene, r.best, r.artifacts.clusters)
    assert (after.truth["object_id"] > 0).sum() == 0  # both boxes were under the cups
    assert after.affordance.max() == 0
    again = plan(after, Gripper.load("two_cup"))
    assert again.best is None


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    from console.app import ConsoleApp

    a = ConsoleApp(
        "builtin:two_boxes",
        fast_cell(),
        port=free_port(),
        audit_path=Path(tmp_path_factory.mktemp("audit")) / "audit.db",
    )
    deadline = time.monotonic() + 30
    while not a.plan_times and time.monotonic() < deadline:  # planned and drawn
        time.sleep(0.05)
    yield a
    a.close()


def test_app_plans_on_start_and_draws_the_layers(app) -> None:  # type: ignore[no-untyped-def]
    assert app.view is not None and app.view.result.kind == "multi"
    for layer in ("points", "voxels", "kernel hits", "candidates", "selected", "bin"):
        assert app.layers.handles[layer], layer
    assert "plan" in app.md_timing.content
    assert app.audit.events(kind="plan")


def test_parameter_change_replans(app) -> None:  # type: ignore[no-untyped-def]
    before = len(app.plan_times)
    app.sl_voxel.value = 8.0  # what the slider does when moved in a browser
    deadline = time.monotonic() + 30
    while len(app.plan_times) == before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(app.plan_times) > before
    assert app.view.result.stage("voxel grid").detail["voxel_size_mm"] == pytest.approx(8.0)
    before = len(app.plan_times)
    app.sl_voxel.value = 5.0
    while len(app.plan_times) == before and time.monotonic() < deadline + 30:
        time.sleep(0.05)


def test_approval_needs_control_and_goes_through_the_bridge(app) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ControlError):
        app.approve(None)
    assert app.sim.valve.history == []
    plan_id = app.view.plan_id
    g = app.view.result.ranked.grasp(0, app.gripper.valve_channels)
    app.arbiter.request(-1)  # the console's own session (no browser) takes control
    approval = app.approve(None)
    app.cycle_thread.join(30)
    assert app.last_report is not None and app.last_report.ok, app.last_report
    assert app.sim.valve.history[0] == {
        str(i): ("on" if a else "off") for i, a in enumerate(g.active)
    }
    rec = app.audit.events(kind="approval", command_id=approval)
    assert rec and rec[0].plan_id == plan_id
    app.arbiter.release(-1)


def test_generated_bin_resettles_after_a_pick(tmp_path: Path) -> None:
    from console.app import ConsoleApp

    app = ConsoleApp(
        "generated:boxes:2", fast_cell(), port=free_port(), audit_path=tmp_path / "audit.db"
    )
    try:
        deadline = time.monotonic() + 60
        while not app.plan_times and time.monotonic() < deadline:
            time.sleep(0.05)
        assert app.bin_sim is not None and app.view.result.kind == "multi"
        before = int(app.bin_sim.present.sum())
        drawn = len(app.plan_times)
        app.arbiter.request(-1)
        app.approve(None)
        app.cycle_thread.join(60)
        assert app.last_report.ok, app.last_report.reason
        assert int(app.bin_sim.present.sum()) < before  # the picked boxes left the bin
        gone = set(np.flatnonzero(~app.bin_sim.present) + 1)
        assert not gone & set(np.unique(app.scene.truth["object_id"]).tolist())
        while len(app.plan_times) == drawn and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(app.plan_times) > drawn  # and the console planned again on what is left
    finally:
        app.close()


def test_upload_of_a_scene_and_of_a_zipped_suction_fcn_folder(
    app,
    real_dir: Path,  # type: ignore[no-untyped-def]
    tmp_path: Path,
) -> None:
    import io
    import zipfile

    from viser._gui_handles import UploadedFile

    scene = builtin_scene("large_box")
    scene.save(tmp_path / "mine.npz")
    app._on_upload(None, UploadedFile("mine.npz", (tmp_path / "mine.npz").read_bytes()))
    assert app.scene.name == "large_box" and app.bin_sim is None
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for f in real_dir.iterdir():
            z.write(f, f"demo/{f.name}")
    app._on_upload(None, UploadedFile("demo.zip", buf.getvalue()))
    assert app.scene.shape == (480, 640) and app.scene.color is not None
    before = app.scene
    app._on_upload(None, UploadedFile("notes.txt", b"hello"))
    assert app.scene is before  # refused with a notification, nothing changed
    events = [e.payload.get("source") for e in app.audit.events(kind="state")]
    assert "upload:mine.npz" in events and "upload:demo.zip" in events
    app.set_scene_source("builtin:two_boxes")


def test_grasp_number_field_selects(app) -> None:  # type: ignore[no-untyped-def]
    app.set_scene_source("builtin:two_boxes")
    drawn = len(app.plan_times)
    deadline = time.monotonic() + 30
    while len(app.plan_times) == drawn and time.monotonic() < deadline:
        time.sleep(0.02)
    n = app.view.result.ranked.count
    app.num_grasp.value = min(3, n)  # what typing a number in the browser does
    deadline = time.monotonic() + 10
    while app.view.selected != min(3, n) - 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert app.view.selected == min(3, n) - 1
    assert f"**Grasp {min(3, n)} of {n}**" in app.md_selected.content
    app.select(0)
    assert int(app.num_grasp.value) == 1
