"""Who is up on a cell: the liveliness tokens its controllers and bridge hold
(``multicup/<cell>/alive/<who>``, :class:`~robot_bridge.protocol.keys.Keys`)."""

from __future__ import annotations

import time
from typing import Any

from robot_bridge.protocol.keys import Keys


def wait_alive(
    session: Any, keys: Keys, who: tuple[str, ...] = ("arm", "valve"), timeout_s: float = 5.0
) -> bool:
    """Wait until every one of ``who`` holds its token on the Zenoh ``session`` (their
    queryables are up by then); False when ``timeout_s`` seconds pass first."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        seen = {
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in session.liveliness().get(keys.alive("*"), timeout=1.0)
            if r.ok is not None
        }
        if set(who) <= seen:
            return True
        time.sleep(0.05)
    return False
