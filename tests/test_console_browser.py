"""The console end to end in a real headless Chromium (Debian's, driven by Playwright): the
layers on the canvas, control between two browsers, approval, e-stop, and the two rules a
watcher and a lost holder must not break."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from console_helpers import chromium, started_console, wait_for

from console.session.operator_session import LOCAL

SHOTS = (
    Path(os.environ.get("MULTICUP_SCREENSHOTS", ""))
    if os.environ.get("MULTICUP_SCREENSHOTS")
    else None
)


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    a = started_console(tmp_path_factory.mktemp("audit"))
    yield a
    a.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from chromium()


def open_page(browser: Any, app: Any) -> Any:
    page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.wait_for_selector("canvas", timeout=60000)
    page.get_by_role("button", name="Approve", exact=True).wait_for(timeout=60000)
    return page


def use_scene(app: Any, source: str) -> None:
    """Load a fresh copy of the scene as the console's own operator, and wait for its plan."""
    assert wait_for(lambda: not app._cycle_running(), timeout=120)  # a pick may be finishing
    assert app.arbiter.request(LOCAL)
    try:
        if app.source == source:  # choosing the entry shown again changes nothing
            app.set_scene_source("builtin:two_boxes")
        drawn = len(app.plan_times)
        app.set_scene_source(source)
        assert wait_for(lambda: len(app.plan_times) > drawn and app.view.count >= 3)
    finally:
        app.arbiter.release(LOCAL)


def take_control(page: Any, app: Any) -> int:
    page.get_by_role("button", name="Take control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is not None)
    return int(app.arbiter.state.holder)


def holder_and_watcher(browser: Any, app: Any) -> tuple[Any, Any, int]:
    """On a fresh large box: two pages, the first holding control (its client id last)."""
    use_scene(app, "builtin:large_box")
    holder = open_page(browser, app)
    watcher = open_page(browser, app)
    return holder, watcher, take_control(holder, app)


def red_pixels(page: Any) -> int:
    """Pixels of the affordance colour for 1.0 (the boxes' tops) in the 3D canvas."""
    from io import BytesIO

    from PIL import Image

    img = np.asarray(Image.open(BytesIO(page.locator("canvas").first.screenshot())).convert("RGB"))
    # Left of the GUI panel (which floats over the canvas), above the axes gizmo in the corner.
    img = img[: img.shape[0] - 100, : int(img.shape[1] * 0.6)]
    r, g, b = img[..., 0].astype(int), img[..., 1].astype(int), img[..., 2].astype(int)
    return int(np.count_nonzero((r > 180) & (r < 245) & (g > 15) & (g < 75) & (b < 60)))


def test_page_loads_and_the_canvas_renders_the_layers(browser: Any, app: Any) -> None:
    page = open_page(browser, app)
    assert page.get_by_text("multi-cup").first.is_visible()
    if SHOTS:
        SHOTS.mkdir(parents=True, exist_ok=True)
        time.sleep(5)
        page.screenshot(path=str(SHOTS / "console-operate.png"))
    # The tote's base frame has a red axis too: hide that layer so red means affordance.
    page.get_by_role("tab", name="Layers").click()
    page.get_by_text("bin", exact=True).click()
    assert wait_for(lambda: app.layers.visible["bin"] is False)
    assert wait_for(lambda: red_pixels(page) > 150, timeout=60, step=1.0)
    shown = red_pixels(page)
    # Turning the point-cloud layer off removes its pixels from the canvas, and back on.
    page.get_by_text("points", exact=True).click()
    assert wait_for(lambda: app.layers.visible["points"] is False)
    assert wait_for(lambda: red_pixels(page) < shown / 10, timeout=60, step=1.0)
    page.get_by_text("points", exact=True).click()
    assert wait_for(lambda: red_pixels(page) > shown / 2, timeout=60, step=1.0)
    page.get_by_text("bin", exact=True).click()
    page.get_by_role("tab", name="Operate").click()
    page.close()


def test_second_browser_cannot_approve_while_the_first_holds_control(
    browser: Any, app: Any
) -> None:
    first = open_page(browser, app)
    second = open_page(browser, app)
    first.get_by_role("button", name="Take control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is not None)
    holder = app.arbiter.state.holder
    second.get_by_role("button", name="Approve", exact=True).click()
    second.get_by_text("holds control").first.wait_for(timeout=20000)
    assert app.sim.valve.history == [] and app.arbiter.state.holder == holder
    # Asking for control queues the request and tells the holder.
    second.get_by_role("button", name="Take control", exact=True).click()
    assert wait_for(lambda: len(app.arbiter.state.waiting) == 1)
    first.get_by_text("asks for control").first.wait_for(timeout=20000)
    first.get_by_role("button", name="Release control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder not in (None, holder))
    second.get_by_role("button", name="Release control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is None)
    first.close()
    second.close()


def test_approve_opens_exactly_the_active_cups(browser: Any, app: Any) -> None:
    page = open_page(browser, app)
    page.get_by_role("button", name="Take control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is not None)
    grasp = app.view.result.ranked.grasp(app.view.selected, app.gripper.valve_channels)
    expected = {str(i): ("on" if a else "off") for i, a in enumerate(grasp.active)}
    page.get_by_role("button", name="Approve", exact=True).click()
    assert wait_for(lambda: app.last_report is not None and not app._cycle_running(), timeout=60)
    assert app.last_report.ok, app.last_report.reason
    assert app.sim.valve.history[0] == expected
    page.get_by_text("Pick done").first.wait_for(timeout=20000)
    if SHOTS:
        page.screenshot(path=str(SHOTS / "console-after-pick.png"))
    page.get_by_role("button", name="Release control", exact=True).click()
    page.close()


def test_a_watchers_next_and_grasp_number_leave_the_holders_selection(
    browser: Any, app: Any
) -> None:
    holder, watcher, holder_id = holder_and_watcher(browser, app)
    chosen = 2
    field = holder.get_by_label("Grasp #")
    field.fill(str(chosen + 1))
    field.press("Enter")
    assert wait_for(lambda: app.view.selected == chosen)
    plan_id = app.view.plan_id
    # The watcher presses Next and types a number: both refused, nothing moves.
    watcher.get_by_role("button", name="Next", exact=True).click()
    refusal = watcher.get_by_text("select a grasp: refused")
    refusal.first.wait_for(timeout=20000)
    # Notifications close after 8 s: wait for this one to go, so that the next refusal is
    # seen as new however slowly the machine answers.
    assert wait_for(lambda: refusal.count() == 0)
    theirs = watcher.get_by_label("Grasp #")
    # The watcher's field shows the holder's choice first; typing the value it already shows
    # would send no change (on a loaded machine the sync can come late).
    assert wait_for(lambda: theirs.input_value() == str(chosen + 1))
    theirs.fill("1")
    theirs.press("Enter")
    assert wait_for(lambda: refusal.count() >= 1)
    assert app.view.selected == chosen and app.view.plan_id == plan_id
    # The shared field shows the holder's choice again, in both browsers.
    assert wait_for(lambda: theirs.input_value() == str(chosen + 1))
    assert wait_for(lambda: field.input_value() == str(chosen + 1))
    # What the holder approves is the grasp the holder selected.
    seen = len(app.audit.events(kind="approval"))
    report = app.last_report
    holder.get_by_role("button", name="Approve", exact=True).click()
    assert wait_for(lambda: len(app.audit.events(kind="approval")) > seen)
    # The cycle's own report, not merely "no cycle running": the cycle may not have begun
    # when the approval is on record.
    assert wait_for(lambda: app.last_report is not report and not app._cycle_running(), 120)
    rec = app.audit.events(kind="approval")[seen]
    assert rec.payload["grasp_index"] == chosen and rec.plan_id == plan_id
    assert rec.session == f"browser-{holder_id}"
    holder.get_by_role("button", name="Release control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is None)
    holder.close()
    watcher.close()


def test_closing_the_holders_page_stops_auto_mode_before_the_next_pick(
    browser: Any, app: Any
) -> None:
    holder, watcher, holder_id = holder_and_watcher(browser, app)
    fast = app.bridge.cell
    # A pick long enough (about 15 s) to close the page in, even when the option's click
    # returns late on a loaded machine (at 1 rad/s a whole pick once ended before it did).
    app.bridge.cell = replace(fast, joint_speed=0.4)
    seen = len(app.audit.events(kind="approval"))
    try:
        holder.get_by_role("combobox", name="Mode", exact=True).click()
        holder.get_by_role("option", name="auto").click()

        def why() -> str:  # what the console did instead, for the failure message
            faults = [e.payload for e in app.audit.events(kind="fault")][-3:]
            modes = [e.payload for e in app.audit.events(kind="state")][-3:]
            return f"mode {app.mode}, report {app.last_report}, faults {faults}, states {modes}"

        # The approved pick is under way (its cycle runs; the arm moves in most of it).
        assert wait_for(lambda: app._cycle_running(), timeout=60, step=0.01), why()
        drawn = len(app.plan_times)
        holder.context.close()  # the holder's browser goes away mid-pick
        assert wait_for(lambda: app.arbiter.state.holder is None and app.mode == "manual")
        watcher.get_by_text("Auto mode stopped").first.wait_for(timeout=20000)
        # The approved pick under way finishes; the console plans again; no pick follows.
        assert wait_for(lambda: not app._cycle_running(), timeout=120)
        assert app.last_report is not None and app.last_report.ok, app.last_report.reason
        assert wait_for(lambda: len(app.plan_times) > drawn)
        for t in threading.enumerate():
            if t.name == "auto step":
                t.join(10)
        assert not app._cycle_running()
    finally:
        app.bridge.cell = fast
    approvals = app.audit.events(kind="approval")[seen:]
    assert [(a.session, a.payload["mode"]) for a in approvals] == [
        (f"browser-{holder_id} (auto)", "auto")
    ]
    # The pick's end also records the bin's new scene epoch (approvals, #31): not this test's.
    states = [
        e.payload for e in app.audit.events(kind="state") if e.payload["what"] != "scene epoch"
    ]
    assert {"what": "control lost", "client": holder_id}.items() <= states[-2].items()
    assert states[-1]["what"] == "mode" and states[-1]["mode"] == "manual"
    watcher.close()


def test_estop_halts_a_cycle(browser: Any, app: Any) -> None:
    use_scene(app, "builtin:large_box")
    page = open_page(browser, app)
    take_control(page, app)
    app.last_report = None
    # Slow moves for this pick, so that the e-stop lands mid-cycle.
    fast = app.bridge.cell
    app.bridge.cell = replace(fast, joint_speed=0.3)
    page.get_by_role("button", name="Approve", exact=True).click()
    assert wait_for(lambda: app.sim.arm.phase == "moving", timeout=30, step=0.01)
    page.get_by_role("button", name="E-STOP", exact=True).click()
    assert wait_for(lambda: app.last_report is not None, timeout=30)
    assert not app.last_report.ok and "e-stop" in app.last_report.reason
    assert wait_for(lambda: app.sim.arm.phase == "estop", timeout=10)
    assert app.bridge.estopped
    page.get_by_text("E-STOP ACTIVE").first.wait_for(timeout=20000)
    app.bridge.cell = fast
    page.get_by_role("button", name="Release e-stop", exact=True).click()
    assert wait_for(lambda: not app.bridge.estopped)
    page.close()
