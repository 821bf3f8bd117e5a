"""What the console's tests share: waiting for a condition, a console on the fast cell, a
browser as viser's handlers see it, and Debian's headless Chromium."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bridge_helpers import fast_cell, free_port

from console.access.logins import Logins


def wait_for(cond: Callable[[], Any], timeout: float = 30.0, step: float = 0.1) -> bool:
    """Poll ``cond`` until it is true or ``timeout`` seconds have passed (a bounded loop)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return False


def started_console(audit_dir: Path, scene: str = "builtin:two_boxes", **kw: Any) -> Any:
    """A console on the fast simulated cell, on a free loopback port, whose first plan is
    drawn; browsers steer without a login unless ``logins`` says otherwise
    (test_console_auth.py tests the logins)."""
    from console.app import ConsoleApp

    kw.setdefault("logins", Logins.dev_mode())
    app = ConsoleApp(
        scene, fast_cell(), port=free_port(), audit_path=Path(audit_dir) / "audit.db", **kw
    )
    assert wait_for(lambda: bool(app.plan_times), timeout=120), "the console never planned"
    return app


@dataclass
class FakeClient:
    """A browser as viser's handlers see it: an id and a notification inbox."""

    client_id: int
    got: list[tuple[str, str]] = field(default_factory=list)

    def add_notification(self, title: str, body: str, **kw: Any) -> None:
        self.got.append((title, body))


def chromium() -> Iterator[Any]:
    """Debian's headless Chromium driven by Playwright (for a module-scoped fixture)."""
    from playwright.sync_api import sync_playwright

    from console.headless import CHROMIUM
    from console.headless import FLAGS as ARGS

    assert Path(CHROMIUM).exists(), "Debian chromium is expected at /usr/bin/chromium"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()
