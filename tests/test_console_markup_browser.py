"""No outside string is markup, in a real headless Chromium (Debian's, driven by Playwright).

The payload of issue #28 (a ``<style>`` hiding every button, an ``<iframe srcdoc>`` whose script
sets ``window.__pwned``, an ``<img onerror>``, a code fence, a link) goes in through each path
a stranger has: an e-stop's reason and source published by a Zenoh peer (the cycle table, the
toast, an ack's detail), a controller's ack reason (the cycle table, the toast), an upload's
file name and the scene name inside it (the toast, the scene selector, the audit panel's code
block), a camera frame id (the audit panel, live). Each time the page shows the literal
``<iframe`` text, holds no injected element, runs no script, and the E-STOP button stays
visible. Uploads over the cap or from a watcher are refused with a toast, before anything is
buffered.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from console_helpers import chromium, started_console, wait_for

from console.session.operator_session import LOCAL

CAP = 1 * 2**20
PAYLOAD = (
    '<style>/*pwn*/button{visibility:hidden !important}</style><iframe srcdoc="<script>'
    'parent.window.__pwned=1</script>"></iframe><img src="pwn.png" onerror="window.__pwned=2">'
    " ``` **bold** www.evil.com"
)
SOURCE = '<img src="pwn-src.png" onerror="window.__pwned=3">'


def console(tmp: Path, **kw: Any) -> Any:
    return started_console(tmp, kw.pop("scene", "builtin:large_box"), max_upload_bytes=CAP, **kw)


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    a = console(tmp_path_factory.mktemp("audit"))
    yield a
    a.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from chromium()


def open_page(browser: Any, app: Any) -> Any:
    page = browser.new_context(viewport={"width": 1280, "height": 900}).new_page()
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Approve", exact=True).wait_for(timeout=60000)
    return page


def take_control(page: Any, app: Any) -> int:
    page.get_by_role("button", name="Take control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is not None)
    return int(app.arbiter.state.holder)


def injected(page: Any) -> dict[str, Any]:
    """What the payload would have put in the page (viser's own images and styles aside)."""
    return page.evaluate(
        """() => ({
        iframes: document.querySelectorAll('iframe').length,
        imgs: [...document.querySelectorAll('img')]
            .filter(i => (i.getAttribute('src') || '').includes('pwn')).length,
        styles: [...document.querySelectorAll('style')]
            .filter(s => s.textContent.includes('pwn')).length,
        links: [...document.querySelectorAll('a')]
            .filter(a => (a.getAttribute('href') || '').includes('evil')).length,
        pwned: typeof window.__pwned,
        })"""
    )


def assert_inert(page: Any) -> None:
    time.sleep(1.0)  # an onerror or a srcdoc script would have run by now
    assert injected(page) == {
        "iframes": 0,
        "imgs": 0,
        "styles": 0,
        "links": 0,
        "pwned": "undefined",
    }
    assert page.get_by_role("button", name="E-STOP", exact=True).is_visible()


def toast(page: Any, text: str) -> Any:
    return page.locator(".mantine-Notification-root", has_text=text).first


def test_an_estop_reason_and_source_from_a_zenoh_peer_show_as_text(browser: Any, app: Any) -> None:
    from robot_bridge.network.zenoh_session import open_session
    from robot_bridge.protocol.messages import EStop

    page = open_page(browser, app)
    take_control(page, app)
    fast = app.bridge.cell
    app.bridge.cell = replace(fast, joint_speed=0.3)  # the e-stop lands mid-cycle
    peer = open_session(app.cell.zenoh, "client", identity="camera")  # any cell member
    try:
        app.last_report = None
        page.get_by_role("button", name="Approve", exact=True).click()
        assert wait_for(lambda: app.sim.arm.phase == "moving", timeout=30, step=0.01)
        peer.put(app.bridge.keys.estop, EStop(True, SOURCE, PAYLOAD).to_json())
        assert wait_for(lambda: app.last_report is not None, timeout=30)
        assert PAYLOAD in app.last_report.reason and SOURCE in app.last_report.reason
        # The step that stopped (the cycle table, markdown) and the toast (plain text) both
        # show the literal text.
        shown = page.locator("td", has_text='e-stop (<img src="pwn-src.png"').first
        shown.wait_for(timeout=20000)
        assert "<iframe srcdoc=" in shown.inner_text() and "**bold**" in shown.inner_text()
        assert toast(page, "<iframe srcdoc=").is_visible()
        page.get_by_text("E-STOP ACTIVE").first.wait_for(timeout=20000)
        assert_inert(page)
    finally:
        app.bridge.cell = fast
        peer.close()
    page.get_by_role("button", name="Release e-stop", exact=True).click()
    assert wait_for(lambda: not app.bridge.estopped)
    if app.session.held:  # stopped with the part on the cups: let it go where it is
        page.get_by_role("button", name="Release", exact=True).click()
        assert wait_for(lambda: not app.session.held and not app._cycle_running(), 60)
    page.get_by_role("button", name="Release control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is None)
    page.close()


def test_an_ack_reason_from_a_controller_shows_as_text(browser: Any, app: Any) -> None:
    """A controller's refusal reason travels over Zenoh in its ack (the arm's real session
    and key; only the reason is a stranger's) to the cycle table and the toast."""
    from robot_bridge.protocol.messages import Ack

    assert wait_for(lambda: not app._cycle_running() and not app.session.held, 60)
    page = open_page(browser, app)
    take_control(page, app)
    arm = app.sim.arm
    real = arm.server.execute  # what the arm's command server runs for each command
    arm.server.execute = lambda cmd: Ack(cmd.id, False, "rejected", PAYLOAD, arm.state_dict())
    try:
        app.last_report = None
        page.get_by_role("button", name="Approve", exact=True).click()
        assert wait_for(lambda: app.last_report is not None, timeout=30)
        assert PAYLOAD in app.last_report.reason
        shown = page.locator("td", has_text="<iframe srcdoc=").first
        shown.wait_for(timeout=20000)
        assert "**bold**" in shown.inner_text()
        assert toast(page, "<iframe srcdoc=").is_visible()
        assert_inert(page)
    finally:
        arm.server.execute = real
    assert wait_for(lambda: not app._cycle_running(), 30)
    page.get_by_role("button", name="Release control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is None)
    page.close()


def upload(page: Any, name: str, data: bytes) -> None:
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name="Upload .npz or Suction FCN .zip").click()
    chooser.value.set_files({"name": name, "mimeType": "application/octet-stream", "buffer": data})


def test_an_upload_name_a_scene_name_and_an_audit_row_show_as_text(
    browser: Any, app: Any, tmp_path: Path
) -> None:
    from planner.sim.builtin import builtin_scene

    assert wait_for(lambda: not app._cycle_running() and not app.session.held, 60)
    holder, watcher = open_page(browser, app), open_page(browser, app)
    take_control(holder, app)
    for page in (holder, watcher):
        page.get_by_role("tab", name="Planner").click()
    # Short enough for the audit panel's 150-character rows to show it whole.
    name = "<img src=pwn.png>```<iframe>.npz"
    scene = builtin_scene("two_boxes")
    replace(scene, name=PAYLOAD[:190]).save(tmp_path / "s.npz")
    data = (tmp_path / "s.npz").read_bytes()

    # Refused at the start of the transfer: a watcher, and anything over the cap.
    upload(watcher, "w.npz", data)
    toast(watcher, "upload a scene: refused").wait_for(timeout=20000)
    upload(holder, "big.npz", bytes(CAP + 1))
    toast(holder, f"declared {CAP + 1} bytes, expected at most {CAP}").wait_for(timeout=20000)
    assert app.server.gui._current_file_upload_states == {} and app.upload_guard.in_flight() == 0
    button = holder.get_by_role("button", name="Upload .npz or Suction FCN .zip")
    assert wait_for(button.is_enabled, timeout=10)  # freed for the next try

    upload(holder, name, data)
    assert wait_for(lambda: app.source == f"upload:{name}", timeout=60)
    assert app.scene.name == PAYLOAD[:190]
    toast(holder, "Scene loaded").wait_for(timeout=20000)
    assert f"{name}: 640x480" in toast(holder, "Scene loaded").inner_text()
    # The selector shows the label as its text, in both browsers.
    for page in (holder, watcher):
        combo = page.get_by_role("combobox", name="Scene", exact=True)
        assert wait_for(lambda c=combo: c.input_value() == f"upload:{name}", timeout=20)
    # The audit panel's code block shows the row, ``` and all, as text.
    holder.get_by_role("tab", name="Audit").click()
    row = holder.get_by_text('"source":"upload:<img src=pwn.png').first
    row.wait_for(timeout=20000)
    assert "```<iframe>" in row.inner_text()
    for page in (holder, watcher):
        assert_inert(page)
    holder.get_by_role("tab", name="Operate").click()
    holder.get_by_role("button", name="Release control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is None)
    holder.close()
    watcher.close()
    assert app.arbiter.request(LOCAL)
    try:
        app.set_scene_source("builtin:large_box")
    finally:
        app.arbiter.release(LOCAL)


def test_a_camera_frame_id_from_a_zenoh_peer_shows_as_text(browser: Any, tmp_path: Path) -> None:
    from planner.sim.builtin import builtin_scene
    from robot_bridge.network.zenoh_session import open_session
    from robot_bridge.protocol.frames import encode_frame, frame_from_scene
    from robot_bridge.protocol.keys import Keys

    live = console(tmp_path, scene="builtin:two_boxes", live=True, camera_hz=0.2)
    peer = open_session(live.cell.zenoh, "client", identity="camera")
    try:
        fid = "<iframe srcdoc=x></iframe>```f1"
        frame = frame_from_scene(builtin_scene("two_boxes"), cell=live.cell.name, frame_id=fid)

        def planned() -> bool:
            # Published again until planned: a camera frame right after it would supersede it.
            peer.put(Keys(live.cell.name).camera_depth, encode_frame(frame))
            return wait_for(
                lambda: any(fid in str(e.payload) for e in live.audit.events(kind="plan")), 3
            )

        assert wait_for(planned, timeout=90, step=0.0)
        page = open_page(browser, live)
        page.get_by_role("tab", name="Audit").click()
        row = page.get_by_text("-frame-<iframe srcdoc=").first
        row.wait_for(timeout=20000)
        assert "</iframe>```f1" in row.inner_text()
        assert_inert(page)
        page.close()
    finally:
        peer.close()
        live.close()
