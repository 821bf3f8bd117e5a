"""Who may steer the console (issue 28): the users file and its command, logins with roles,
limits and expiry, the person in the audit, ``--dev`` and the hosts, and the websocket's
origin check and TLS, against a real viser server and, for the Login folder, a real Chromium."""

from __future__ import annotations

import io
import json
import os
import shutil
import ssl
import stat
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from bridge_helpers import fast_cell, free_port
from console_helpers import FakeClient, chromium, wait_for

from console.access.logins import AccessError, LoginPolicy, LoginRefusedError, Logins
from console.access.users import UsersError, UsersFile, verify_password
from console.access.users_cli import FIRST_ROLE, FIRST_USER, console_logins
from console.access.web_guard import WebGuard, checked_origin, guarded_serve
from planner.errors import ConfigError

PASSWORDS = {"alice": "alice-operates", "bob": "bob-only-looks", "erin": "erin-engineers"}


@dataclass
class Clock:
    """The logins' clock, moved by the tests (seconds)."""

    t: float = 1000.0

    def __call__(self) -> float:
        return self.t


Browser = FakeClient


def users_file(path: Path) -> UsersFile:
    f = UsersFile(path)
    for name, role in (("alice", "operator"), ("bob", "viewer"), ("erin", "engineer")):
        f.add(name, role, PASSWORDS[name])
    f.save()
    return f


def click(button: Any, client: Browser) -> None:
    """A press of ``button`` by ``client``, as viser delivers it."""
    from viser._gui_handles import GuiEvent

    for cb in list(button._impl.update_cb):
        cb(GuiEvent(client, client.client_id, button))


# -- the users file and its command ---------------------------------------------------------------
def test_the_users_file_keeps_salted_hashes_owner_only(tmp_path: Path) -> None:
    path = tmp_path / "state" / "users.toml"
    f = UsersFile(path)
    f.add("alice", "operator", "same password")
    f.add("bob", "viewer", "same password")
    f.save()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert "same password" not in text
    back = UsersFile.load(path)
    a, b = back.users["alice"], back.users["bob"]
    assert (a.role, b.role) == ("operator", "viewer")
    assert a.password_hash != b.password_hash  # each its own salt
    assert verify_password("same password", a.password_hash)
    assert not verify_password("same passworD", a.password_hash)
    assert not verify_password("", a.password_hash)
    with pytest.raises(UsersError, match="already in"):
        back.add("alice", "engineer", "another one")
    with pytest.raises(UsersError, match="user name"):
        back.add("al ice", "viewer", "long enough")
    with pytest.raises(UsersError, match="expected 8"):
        back.add("carol", "viewer", "short")
    with pytest.raises(UsersError, match="role"):
        back.add("carol", "admin", "long enough")
    os.chmod(path, 0o644)  # readable by others: refused, like ssh refuses a readable key
    with pytest.raises(ConfigError, match="expected 0600"):
        UsersFile.load(path)


def test_the_users_command_adds_lists_changes_and_removes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from console.cli import main

    path = tmp_path / "users.toml"
    where = ["--users", str(path)]

    def run(*argv: str, stdin: str = "") -> int:
        monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
        return main(["console", "users", *argv, *where])

    assert run("add", "alice", "--role", "operator", "--password-stdin", stdin="first-pass\n") == 0
    assert run("add", "erin", "--role", "engineer", "--password-stdin", stdin="erin-pass!\n") == 0
    assert run("add", "alice", "--role", "viewer", "--password-stdin", stdin="whatever1\n") == 2
    assert "already in" in capsys.readouterr().err
    assert run("list") == 0
    out = capsys.readouterr().out
    assert "alice" in out and "operator" in out and "erin" in out and "engineer" in out
    assert verify_password("first-pass", UsersFile.load(path).users["alice"].password_hash)
    assert run("passwd", "alice", "--password-stdin", stdin="second-pass\n") == 0
    h = UsersFile.load(path).users["alice"].password_hash
    assert verify_password("second-pass", h) and not verify_password("first-pass", h)
    assert run("remove", "alice") == 0
    assert run("remove", "alice") == 2
    assert "not in" in capsys.readouterr().err
    # --users before `users` (the console's own flag) names the file too.
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["console", "--users", str(path), "users", "list"]) == 0
    out = capsys.readouterr().out
    assert "erin" in out and "alice" not in out
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_first_start_on_loopback_makes_an_engineer_and_other_hosts_need_users(
    tmp_path: Path,
) -> None:
    policy = LoginPolicy()
    path = tmp_path / "users.toml"
    with pytest.raises(ConfigError, match="users file with at least one user is required"):
        console_logins("0.0.0.0", str(path), False, policy)
    assert not path.exists()
    with pytest.raises(ConfigError, match="only for a console bound to loopback"):
        console_logins("0.0.0.0", str(path), True, policy)
    assert console_logins("127.0.0.1", str(path), True, policy).dev
    said: list[str] = []
    logins = console_logins("127.0.0.1", str(path), False, policy, out=said.append)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    password = said[0].split("password: ")[1].split()[0]
    assert password not in path.read_text()
    login, _ = logins.login(7, FIRST_USER, password)
    assert login.role == FIRST_ROLE == "engineer"
    # The file exists now: the next start prints nothing and makes no one.
    again: list[str] = []
    assert console_logins("127.0.0.1", str(path), False, policy, out=again.append).user_count == 1
    assert again == []
    f = UsersFile.load(path)
    f.remove(FIRST_USER)
    f.save()
    with pytest.raises(ConfigError, match="no users"):
        console_logins("10.0.0.5", str(path), False, policy)


# -- logins without a console ---------------------------------------------------------------------
def test_a_failed_login_says_nothing_about_the_user_and_is_rate_limited(tmp_path: Path) -> None:
    clock = Clock()
    logins = Logins(
        users_file(tmp_path / "u.toml"),
        LoginPolicy(max_failures=3, max_failures_all=5, failure_window_s=60),
        clock,
    )
    with pytest.raises(LoginRefusedError) as unknown:
        logins.login(1, "mallory", "whatever-it-is")
    with pytest.raises(LoginRefusedError) as wrong:
        logins.login(1, "alice", "whatever-it-is")
    assert str(unknown.value) == str(wrong.value) == "login: refused, wrong user name or password"
    with pytest.raises(LoginRefusedError):
        logins.login(1, "alice", "still wrong")
    # Three failures in the window: the right password is refused too, until the window passes.
    with pytest.raises(LoginRefusedError, match="3 failed logins from this browser") as limited:
        logins.login(1, "alice", PASSWORDS["alice"])
    assert limited.value.reason == "rate limited"
    clock.t += 61
    assert logins.login(1, "alice", PASSWORDS["alice"])[0].user == "alice"
    # A new connection is a new client id: the console-wide limit still holds.
    for client in range(10, 15):
        with pytest.raises(LoginRefusedError, match="wrong user name"):
            logins.login(client, "bob", "nope-nope")
    with pytest.raises(LoginRefusedError, match="5 failed logins on this console"):
        logins.login(20, "bob", PASSWORDS["bob"])


def test_a_login_ends_when_idle_too_long_at_its_lifetime_and_when_its_user_changes(
    tmp_path: Path,
) -> None:
    clock = Clock()
    path = tmp_path / "u.toml"
    logins = Logins(users_file(path), LoginPolicy(idle_s=60, lifetime_s=300), clock)
    logins.login(1, "alice", PASSWORDS["alice"])
    for _ in range(6):  # steering every 50 s keeps it alive ...
        clock.t += 50
        logins.require(1, "approve", "operator")
    clock.t += 1  # ... but not past its lifetime
    assert [why for _, why in logins.expire()] == ["the login of 'alice' expired after 5 min"]
    with pytest.raises(AccessError, match=r"alice' expired after .*; log in again"):
        logins.require(1, "approve", "operator")
    logins.login(2, "alice", PASSWORDS["alice"])
    clock.t += 61
    with pytest.raises(AccessError, match="expired after 1 min without a steering action"):
        logins.require(2, "approve", "operator")
    logins.login(3, "erin", PASSWORDS["erin"])
    f = UsersFile.load(path)
    f.set_password("erin", "a new password")
    f.save()
    assert [why for _, why in logins.expire()][-1] == (
        "the login of 'erin' ended: the user's role or password changed"
    )
    assert not logins.allows(3, "viewer")


# -- the console: roles, expiry and the audit, over a real server and simulated cell --------------
@pytest.fixture(scope="module")
def clock() -> Clock:
    return Clock()


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory, clock: Clock) -> Iterator[Any]:
    from console.app import ConsoleApp

    tmp = Path(tmp_path_factory.mktemp("auth"))
    logins = Logins(UsersFile.load(users_file(tmp / "users.toml").path), LoginPolicy(), clock)
    a = ConsoleApp(
        "builtin:two_boxes", fast_cell(), port=free_port(), audit_path=tmp / "a.db", logins=logins
    )
    assert wait_for(lambda: bool(a.plan_times))
    yield a
    a.close()


def state_rows(app: Any, what: str) -> list[Any]:
    return [e for e in app.audit.events(kind="state") if e.payload.get("what") == what]


def test_a_viewer_may_look_and_press_estop_but_not_steer(app: Any) -> None:
    s = app.session
    bob, guest, alice = Browser(101), Browser(102), Browser(103)
    s.login(bob.client_id, "bob", PASSWORDS["bob"])
    with pytest.raises(
        AccessError,
        match="take control: refused, viewer 'bob' may only look; an operator or engineer "
        "must log in",
    ):
        s.take_control(bob.client_id)
    click(app.panels.btn_approve, bob)  # through the app, as a press in the browser
    assert bob.got and bob.got[-1][0] == "Refused" and "may only look" in bob.got[-1][1]
    with pytest.raises(AccessError, match="this browser is not logged in"):
        s.take_control(guest.client_id)
    assert app.arbiter.state.holder is None and app.sim.valve.history == []
    # E-STOP is everyone's: the guest's press stops the cell and is recorded as the guest's.
    click(app.panels.btn_estop, guest)
    assert wait_for(lambda: app.bridge.estopped)
    assert app.audit.events(kind="estop")[-1].session == "browser-102"
    click(app.panels.btn_estop, bob)
    assert app.audit.events(kind="estop")[-1].session == "bob (viewer) browser-101"
    with pytest.raises(AccessError, match="may only look"):
        s.release_estop(bob.client_id)
    s.login(alice.client_id, "alice", PASSWORDS["alice"])
    assert s.take_control(alice.client_id)
    s.release_estop(alice.client_id)
    assert not app.bridge.estopped
    assert app.audit.events(kind="estop")[-1].session == "alice (operator) browser-103"
    s.release_control(alice.client_id)
    for b in (bob, alice):
        s.logout(b.client_id)


def test_an_operator_may_approve_but_not_change_the_scene(app: Any) -> None:
    s, alice = app.session, Browser(104)
    s.login(alice.client_id, "alice", PASSWORDS["alice"])
    assert s.take_control(alice.client_id)
    try:
        with pytest.raises(
            AccessError,
            match="switch the scene: refused, operator 'alice' may not; an engineer must log in",
        ):
            s.set_scene_source(alice.client_id, "builtin:large_box")
        click(app.panels.btn_replan, alice)  # an operator may re-plan ...
        assert not alice.got
        app.panels.dd_gripper._impl.value = "four_cup"  # ... not change the gripper
        for cb in list(app.panels.dd_gripper._impl.update_cb):
            from viser._gui_handles import GuiEvent

            cb(GuiEvent(alice, alice.client_id, app.panels.dd_gripper))
        assert "an engineer must log in" in alice.got[-1][1]
        assert app.panels.dd_gripper.value == app.gripper.name == "two_cup"  # put back
        assert wait_for(lambda: not s.plan_error and s.view is not None and s.view.count > 0)
        approval = s.approve(alice.client_id)
        app.cycle_thread.join(60)
        assert app.last_report is not None and app.last_report.ok, app.last_report
        rec = app.audit.events(kind="approval", command_id=approval)
        assert rec and rec[0].session == "alice (operator) browser-104"
        cycle = app.audit.events(kind="cycle", command_id=approval)
        assert cycle and {e.session for e in cycle} == {"alice (operator) browser-104"}
    finally:
        s.release_control(alice.client_id)
        s.logout(alice.client_id)
    assert state_rows(app, "control released")[-1].session == "alice (operator) browser-104"


def test_an_engineer_may_change_the_scene(app: Any) -> None:
    s, erin = app.session, Browser(105)
    s.login(erin.client_id, "erin", PASSWORDS["erin"])
    assert s.take_control(erin.client_id)
    try:
        assert wait_for(lambda: not app._cycle_running(), 60)
        s.set_scene_source(erin.client_id, "builtin:large_box")
        assert app.source == "builtin:large_box"
        assert state_rows(app, "scene")[-1].session == "erin (engineer) browser-105"
        s.set_scene_source(erin.client_id, "builtin:two_boxes")
    finally:
        s.release_control(erin.client_id)
        s.logout(erin.client_id)


def test_an_expired_login_loses_control_and_must_log_in_again(app: Any, clock: Clock) -> None:
    s, alice = app.session, Browser(106)
    s.login(alice.client_id, "alice", PASSWORDS["alice"])
    assert s.take_control(alice.client_id)
    clock.t += 15 * 60 + 1  # the default idle time, without a steering action
    with pytest.raises(AccessError, match=r"alice' expired after 15 min .*; log in again"):
        s.approve(alice.client_id)
    assert app.arbiter.state.holder is None
    lost = state_rows(app, "control lost")[-1]
    assert lost.session == "alice (operator) browser-106" and "expired" in lost.payload["reason"]
    assert "expired" in state_rows(app, "logout")[-1].payload["reason"]
    s.login(alice.client_id, "alice", PASSWORDS["alice"])
    assert s.take_control(alice.client_id)
    s.release_control(alice.client_id)
    s.logout(alice.client_id)


def test_logins_and_failed_logins_are_audited_without_the_password(app: Any) -> None:
    s = app.session
    with pytest.raises(LoginRefusedError):
        s.login(107, "alice", "not-her-password")
    refused = state_rows(app, "login refused")[-1]
    assert refused.payload["user"] == "alice" and refused.session == "browser-107"
    assert refused.payload["reason"] == "wrong password"
    s.login(107, "alice", PASSWORDS["alice"])
    ok = state_rows(app, "login")[-1]
    assert ok.session == "alice (operator) browser-107" and ok.payload["role"] == "operator"
    s.disconnect(107)
    assert state_rows(app, "logout")[-1].payload["reason"] == "connection lost"
    rows = json.dumps([e.payload for e in app.audit.events(kind="state")])
    assert "not-her-password" not in rows and PASSWORDS["alice"] not in rows
    assert s.logins.current(107) is None


def test_dev_mode_is_refused_off_loopback() -> None:
    from console.app import ConsoleApp

    with pytest.raises(ConfigError, match="only for a console bound to loopback"):
        console_logins("192.168.1.20", None, True, LoginPolicy())
    with pytest.raises(Exception, match="refused, a console without logins may only listen"):
        ConsoleApp("builtin:two_boxes", fast_cell(), host="0.0.0.0", logins=Logins.dev_mode())


# -- the websocket: origins and TLS ---------------------------------------------------------------
def connect(url: str, origin: str | None, **kw: Any) -> Any:
    import viser
    from websockets.sync.client import connect as ws_connect

    return ws_connect(
        url,
        origin=origin,  # type: ignore[arg-type]
        subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
        open_timeout=10,
        **kw,
    )


def test_a_foreign_origin_cannot_open_the_websocket(app: Any) -> None:
    from websockets.exceptions import InvalidStatus

    port = app.server.get_port()
    url = f"ws://127.0.0.1:{port}"
    for evil in ("http://evil.example", f"http://evil.example:{port}", "null"):
        with pytest.raises(InvalidStatus) as refused:
            connect(url, evil)
        assert refused.value.response.status_code == 403
    for own in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", None):
        with connect(url, own) as ws:  # the console's own page: the GUI comes
            assert ws.recv(timeout=10)


def test_the_origins_follow_the_host_and_the_allowlist() -> None:
    guard = WebGuard.from_options(["https://Console.Example.com/", "http://10.0.0.5:8080"])
    assert guard.allow_origins == ("https://console.example.com", "http://10.0.0.5:8080")
    loop = guard.origins("127.0.0.1", 8080)
    assert {"http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080"} <= set(loop)
    assert None in loop and "https://console.example.com" in loop
    lan = guard.origins("192.168.1.20", 8080)
    assert "http://192.168.1.20:8080" in lan and None not in lan
    assert "http://localhost:8080" not in lan
    with pytest.raises(ConfigError, match="no path"):
        checked_origin("https://console.example.com/app")
    with pytest.raises(ConfigError, match="both"):
        WebGuard.from_options([], tls_cert="cert.pem")


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_with_a_certificate_the_websocket_is_wss_and_still_checks_the_origin(
    tmp_path: Path,
) -> None:
    import viser
    from websockets.exceptions import InvalidStatus

    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj",
         "/CN=localhost", "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost",
         "-keyout", str(key), "-out", str(cert)],
        check=True,
        capture_output=True,
    )  # fmt: skip
    guard = WebGuard.from_options([], cert, key)
    port = free_port()
    with guarded_serve(guard, "127.0.0.1", port):
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        trust = ssl.create_default_context(cafile=str(cert))
        url = f"wss://127.0.0.1:{server.get_port()}"
        with connect(url, f"https://127.0.0.1:{server.get_port()}", ssl=trust) as ws:
            assert ws.recv(timeout=10)
        with pytest.raises(InvalidStatus) as refused:
            connect(url, "https://evil.example", ssl=trust)
        assert refused.value.response.status_code == 403
        with pytest.raises(InvalidStatus):  # plain http is not the console's origin now
            connect(url, f"http://127.0.0.1:{server.get_port()}", ssl=trust)
    finally:
        server.stop()


# -- the Login folder in a real browser ----------------------------------------------------------
@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from chromium()


def test_a_browser_logs_in_through_the_login_folder_and_takes_control(
    app: Any, browser: Any
) -> None:
    before = set(app.login_panels)
    page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Log in", exact=True).wait_for(timeout=60000)
    assert wait_for(lambda: set(app.login_panels) - before)
    (client,) = set(app.login_panels) - before
    panel = app.login_panels[client]

    def field(handle: Any) -> Any:
        label = f'label[for="{handle._impl.uuid}"]'
        return page.locator(f"div:has(> div > p > {label}) > div:last-child input")

    # Not logged in: Take control is refused, and says why.
    page.get_by_role("button", name="Take control", exact=True).click()
    page.get_by_text("not logged in").first.wait_for(timeout=20000)
    assert app.arbiter.state.holder is None
    user, password = field(panel.user), field(panel.password)
    assert password.evaluate("e => getComputedStyle(e).webkitTextSecurity") == "disc"
    user.fill("alice")
    password.fill(PASSWORDS["alice"])
    # The typed values reach the server before the press is sent.
    assert wait_for(lambda: panel.password.value == PASSWORDS["alice"], 20)
    page.get_by_role("button", name="Log in", exact=True).click()
    assert wait_for(lambda: app.session.logins.current(client) is not None, 20)
    page.get_by_text("Logged in as").first.wait_for(timeout=20000)
    assert panel.password.value == ""  # not kept once used
    page.get_by_role("button", name="Take control", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder == client, 20)
    assert state_rows(app, "login")[-1].session == f"alice (operator) browser-{client}"
    page.get_by_role("button", name="Log out", exact=True).click()
    assert wait_for(lambda: app.arbiter.state.holder is None, 20)
    assert app.session.logins.current(client) is None
    page.close()
