"""A hostile browser against the console, without a browser: values no widget offers (a server
path for the scene or the gripper, NaN for a slider, 1e308 for the grasp number), widget
properties a client has no business setting, and uploads that are too large, malformed or from
a browser without control. Each is refused with what was sent and what is allowed, and nothing
changes; refused uploads are never buffered."""

from __future__ import annotations

import asyncio
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from console_helpers import FakeClient, started_console

from console.screen.gui_values import GuiValueError
from console.session.operator_session import LOCAL
from planner.sim.builtin import builtin_scene

HOLDER, WATCHER = 7, 8
CAP = 2 * 2**20


Browser = FakeClient


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    a = started_console(tmp_path_factory.mktemp("audit"), max_upload_bytes=CAP)
    assert a.session.take_control(HOLDER)
    yield a
    a.close()


def send(widget: Any, value: Any, browser: Browser) -> None:
    """What viser does with a websocket update of ``widget``: the value is cast to the widget's
    type (a checkbox's to bool, a number's to int or float) and taken, then the update handlers
    run with that browser as the event's client."""
    from viser._gui_handles import GuiEvent

    widget._impl.value = type(widget._impl.value)(value)
    for cb in list(widget._impl.update_cb):
        cb(GuiEvent(browser, browser.client_id, widget))


def refused(browser: Browser) -> str:
    assert browser.got, "nothing was refused"
    title, body = browser.got.pop()
    assert title == "Refused", (title, body)
    return body


@pytest.mark.parametrize(
    ("widget", "value", "match"),
    [
        ("dd_scene", "/etc/passwd", r"scene: found '/etc/passwd', expected one of generated:"),
        ("dd_scene", "../../etc/passwd.npz", r"scene: found '\.\./\.\./etc/passwd\.npz'"),
        ("dd_gripper", "/etc/passwd", r"gripper: found '/etc/passwd', expected one of"),
        ("dd_gripper", "static/grippers/two_cup.toml", r"gripper: found 'static/grippers/two"),
        ("dd_affordance", "learned:/etc/passwd", r"affordance: found 'learned:/etc/passwd'"),
        ("dd_mode", "<b>auto</b>", r"mode: found '<b>auto</b>', expected one of manual, auto"),
        ("dd_engine", "gpu", r"Engine: found 'gpu', expected one of sparse, dense"),
        ("dd_alpha", "1e-9", r"Delta-alpha \(deg\): found '1e-9', expected one of 5, 10"),
        ("sl_voxel", math.nan, r"Voxel size \(mm\): found nan, expected a number in \[3, 12\]"),
        ("sl_voxel", 0.001, r"Voxel size \(mm\): found 0\.001"),
        ("sl_aff", math.inf, r"Affordance threshold: found inf"),
        ("sl_tol", -5.0, r"Normal tolerance \(deg\): found -5\.0"),
        ("sl_mincups", 1000, r"Min cups: found 1000, expected a whole number in \[2, 4\]"),
        ("num_grasp", 1e308, r"Grasp #: found 1000000000.*, expected a whole number in \[1, "),
        ("num_grasp", 0, r"Grasp #: found 0"),
        ("num_grasp", -3, r"Grasp #: found -3"),
    ],
)
def test_a_value_no_widget_offers_is_refused_and_undone(
    app: Any, widget: str, value: Any, match: str
) -> None:
    holder = Browser(HOLDER)
    before = (app.source, app.gripper.name, app.session.affordance, app.mode, app.config)
    selected, plan_id = app.view.selected, app.view.plan_id
    w = getattr(app.panels, widget)
    shown = w.value
    send(w, value, holder)
    assert re.search(match, refused(holder)), holder.got
    assert (app.source, app.gripper.name, app.session.affordance, app.mode, app.config) == before
    assert app.view.selected == selected and app.view.plan_id == plan_id
    # The shared widget shows the session's state again, for everyone.
    assert w.value == shown or (isinstance(shown, float) and np.isclose(w.value, shown))


def test_the_session_itself_refuses_a_path(app: Any, tmp_path: Path) -> None:
    # A readable scene file that is not one of the console's sources is not read either.
    builtin_scene("two_boxes").save(tmp_path / "real.npz")
    for source in ("/etc/passwd", str(tmp_path / "real.npz")):
        with pytest.raises(GuiValueError, match="scene: found"):
            app.session.set_scene_source(LOCAL, source)
    with pytest.raises(GuiValueError, match="gripper: found '/etc/passwd'"):
        app.session.set_gripper(LOCAL, "/etc/passwd")
    with pytest.raises(GuiValueError, match="mode: found 'x'"):
        app.session.set_mode(LOCAL, "x")
    assert app.source == "builtin:two_boxes"


def test_hits_values_are_checked_for_everyone(app: Any) -> None:
    watcher = Browser(WATCHER)
    send(app.panels.dd_hits, "<img src=x>", watcher)
    assert "Kernel hits of: found '<img src=x>'" in refused(watcher)
    assert app.panels.dd_hits.value == "all orientations"


def run_on_viser(app: Any, coro: Any) -> None:
    asyncio.run_coroutine_threadsafe(coro, app.server._event_loop).result(10)


def handlers(app: Any, kind: str) -> list[Any]:
    from viser import _messages

    return list(app.server.gui._websock_interface._incoming_handlers[getattr(_messages, kind)])


def test_a_browser_may_set_only_a_widgets_value(app: Any) -> None:
    from viser import _messages

    (update,) = handlers(app, "GuiUpdateMessage")
    cb = app.panels.cb_layers["bin"]
    dd = app.panels.dd_scene
    for uuid, props in (
        (cb._impl.uuid, {"visible": False}),
        (cb._impl.uuid, {"value": False, "label": "<img src=x>"}),
        (dd._impl.uuid, {"options": ["/etc/passwd"]}),
        (app.panels.btn_estop._impl.uuid, {"visible": False}),
    ):
        run_on_viser(app, update(WATCHER, _messages.GuiUpdateMessage(uuid, props)))
    assert cb.visible and cb.label == "bin" and cb.value is True
    assert "/etc/passwd" not in dd.options and app.panels.btn_estop.visible
    # A value alone still goes through (no browser is connected, so no handler runs here).
    run_on_viser(app, update(WATCHER, _messages.GuiUpdateMessage(cb._impl.uuid, {"value": False})))
    assert cb.value is False
    cb.value = True


def start(app: Any, client: int, transfer: str, size: int, parts: int, name: str = "a.npz") -> None:
    from viser import _messages

    msg = _messages.FileTransferStartUpload(
        app.panels.up_scene._impl.uuid, transfer, name, "application/octet-stream", parts, size
    )
    for h in handlers(app, "FileTransferStartUpload"):
        h(client, msg)


def part(app: Any, client: int, transfer: str, index: int, content: bytes) -> None:
    from viser import _messages

    msg = _messages.FileTransferPart(app.panels.up_scene._impl.uuid, transfer, index, content)
    for h in handlers(app, "FileTransferPart"):
        h(client, msg)


def buffered(app: Any) -> dict[str, Any]:
    return dict(app.server.gui._current_file_upload_states)


def test_uploads_are_refused_before_anything_is_buffered(app: Any, tmp_path: Path) -> None:
    refusals: list[tuple[int, str]] = []
    guard = app.upload_guard
    tell = guard.refuse
    guard.refuse = lambda client, message: refusals.append((client, message))
    try:
        start(app, WATCHER, "t-watch", 1000, 1)  # a watcher: no control
        start(app, HOLDER, "t-big", 10**12, 2 * 10**6)  # declared far over the cap
        start(app, HOLDER, "t-cap", CAP + 1, 5)
        start(app, HOLDER, "t-parts", 100_000, 10**6)  # a million one-byte parts
        start(app, HOLDER, "t-ctrl", 10, 1, name="a\nb.npz")
        start(app, HOLDER, "t-long", 10, 1, name="x" * 300 + ".npz")
        assert buffered(app) == {} and guard.in_flight() == 0
        why = [m for _, m in refusals]
        assert [c for c, _ in refusals] == [WATCHER] + [HOLDER] * 5
        assert "upload a scene: refused, browser 7 holds control" in why[0]
        assert f"declared {10**12} bytes, expected at most {CAP} (2 MiB)" in why[1]
        assert f"declared {CAP + 1} bytes" in why[2]
        assert "declared 1000000 parts for 100000 bytes, expected 1 to 7" in why[3]
        assert "control characters" in why[4] and "expected 1 to 255" in why[5]
        # Parts of a refused transfer are dropped, never buffered.
        part(app, WATCHER, "t-watch", 0, bytes(1000))
        assert buffered(app) == {}

        # A transfer whose parts go past its declared size is ended.
        start(app, HOLDER, "t-lie", 100, 1)
        assert "t-lie" in buffered(app) and guard.in_flight() == 1
        start(app, HOLDER, "t-second", 100, 1)  # one at a time per browser
        assert "another upload from this browser" in refusals[-1][1]
        part(app, WATCHER, "t-lie", 0, bytes(10))  # not the watcher's transfer: dropped
        assert buffered(app)["t-lie"]["parts"] == {}
        part(app, HOLDER, "t-lie", 0, bytes(5000))
        assert buffered(app) == {} and guard.in_flight() == 0
        assert "more than the declared 100 bytes" in refusals[-1][1]

        # A real one passes, part by part, duplicates and strays dropped.
        builtin_scene("two_boxes").save(tmp_path / "mine.npz")
        raw = (tmp_path / "mine.npz").read_bytes()
        chunks = [raw[i : i + 512 * 1024] for i in range(0, len(raw), 512 * 1024)]
        start(app, HOLDER, "t-ok", len(raw), len(chunks), name="mine.npz")
        part(app, HOLDER, "t-ok", 0, chunks[0])
        part(app, HOLDER, "t-ok", 0, chunks[0])
        part(app, HOLDER, "t-ok", len(chunks) + 3, b"x")
        for i, c in enumerate(chunks[1:], start=1):
            part(app, HOLDER, "t-ok", i, c)
        assert guard.in_flight() == 0 and buffered(app) == {}
        assert app.panels.up_scene.value.name == "mine.npz"
        assert app.panels.up_scene.value.content == raw
    finally:
        guard.refuse = tell


def test_a_departed_browser_leaves_no_transfer(app: Any) -> None:
    guard = app.upload_guard
    start(app, HOLDER, "t-gone", 100, 1)
    assert guard.in_flight() == 1
    guard._forget(HOLDER)
    assert guard.in_flight() == 0
    app.server.gui._current_file_upload_states.pop("t-gone", None)
