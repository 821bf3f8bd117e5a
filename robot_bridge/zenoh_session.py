"""Opening Zenoh sessions the cell's way: loopback by default, no multicast scouting, the
liveliness lease, credentials and TLS from the cell config."""

from __future__ import annotations

import json
from typing import Any, Literal

from robot_bridge.cell_config import ZenohSettings
from robot_bridge.errors import BridgeError


def zenoh_config(
    settings: ZenohSettings, role: Literal["router", "client"], extra: dict[str, Any] | None = None
) -> Any:
    """A ``zenoh.Config``: the router listens on ``router_endpoint``; clients connect to it."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(role))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    ep = [settings.router_endpoint]
    c.insert_json5("listen/endpoints", json.dumps(ep if role == "router" else []))
    c.insert_json5("connect/endpoints", json.dumps(ep if role == "client" else []))
    c.insert_json5("transport/link/tx/lease", str(int(settings.lease_ms)))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    auth: dict[str, str] = {}
    if settings.user:
        auth.update(user=settings.user, password=settings.password)
    if role == "router" and settings.credentials_file:
        auth["dictionary_file"] = settings.credentials_file
    if auth:
        c.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    if settings.tls_root_ca:
        tls = {"root_ca_certificate": settings.tls_root_ca}
        if settings.tls_certificate:
            key = "listen" if role == "router" else "connect"
            tls[f"{key}_certificate"] = settings.tls_certificate
            tls[f"{key}_private_key"] = settings.tls_private_key
        c.insert_json5("transport/link/tls", json.dumps(tls))
    for k, v in (extra or {}).items():
        c.insert_json5(k, json.dumps(v))
    return c


def open_session(
    settings: ZenohSettings, role: Literal["router", "client"], extra: dict[str, Any] | None = None
) -> Any:
    """Open a session or raise :class:`BridgeError` naming the endpoint."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(settings, role, extra))
    except zenoh.ZError as exc:
        what = "listen on" if role == "router" else "connect to"
        raise BridgeError(
            f"zenoh: cannot {what} {settings.router_endpoint} ({exc}); is the cell running "
            "(multicup sim-cell), are the endpoint and credentials right?"
        ) from exc


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 right now (for tests, benchmarks and demos)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
