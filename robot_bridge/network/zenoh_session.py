"""Opening Zenoh sessions the cell's way: loopback by default, no multicast scouting, the
liveliness lease, TLS from the cell config, and each component's own identity: a client logs in
with its identity's user/password (:mod:`robot_bridge.network.cell_credentials`), the router
admits only the cell's identities and applies the cell's access control
(:mod:`robot_bridge.network.cell_acl`)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

from robot_bridge.cell_config import ZenohSettings
from robot_bridge.errors import BridgeError
from robot_bridge.network.cell_acl import trusting_routers
from robot_bridge.network.cell_credentials import INIT_HINT, CellCredentials

MODES = ("router", "client")

PEER_REFUSED = (
    "expected 'client' (or 'router' for the cell's router): the cell's router does not route "
    "between peer-mode sessions (Zenoh 1.10: two peers connected only to it never see each "
    "other's tokens or data), and peers may link to each other directly, outside the router's "
    "access control; connect as a client with your identity's user/password "
    "(docs/security-cell.md)"
)


def credentials(settings: ZenohSettings) -> CellCredentials:
    """The cell's credentials folder named by ``settings``."""
    if not settings.credentials_dir:
        raise BridgeError(
            "zenoh: no credentials_dir in the cell's [zenoh] settings, expected the cell's "
            "credentials folder (CellConfig.load fills it in)"
        )
    return CellCredentials(Path(settings.credentials_dir))


def zenoh_config(
    settings: ZenohSettings,
    role: Literal["router", "client"],
    extra: dict[str, Any] | None = None,
    *,
    identity: str = "",
    trusted_routers: Iterable[str] = (),
) -> Any:
    """A ``zenoh.Config``: the router listens on ``router_endpoint`` with the cell's dictionary
    and access control (also giving the routers ``trusted_routers``, Zenoh ids, that it
    connects to everything, :func:`~robot_bridge.network.cell_acl.trusting_routers`); a client
    connects to it as ``identity``."""
    import zenoh

    mode = (extra or {}).get("mode", role)
    if role not in MODES or mode != role:
        raise BridgeError(f"zenoh mode {mode!r}: refused, {PEER_REFUSED}")
    if role == "client" and not identity:
        raise BridgeError(
            "zenoh client: no identity given, expected one of the cell's identities (bridge, "
            "arm, valve, camera, planner, console)"
        )
    creds = credentials(settings)
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(role))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    ep = [settings.router_endpoint]
    c.insert_json5("listen/endpoints", json.dumps(ep if role == "router" else []))
    c.insert_json5("connect/endpoints", json.dumps(ep if role == "client" else []))
    c.insert_json5("transport/link/tx/lease", str(int(settings.lease_ms)))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    who = "router" if role == "router" else identity
    auth = {"user": who, "password": creds.secret(who)}
    if role == "router":
        # Without a dictionary the router would admit anyone; with it, only the cell's
        # identities, each then held to its rights.
        if not creds.dictionary_path.is_file():
            raise BridgeError(
                f"the router's dictionary: no file at {creds.dictionary_path}; {INIT_HINT}"
            )
        auth["dictionary_file"] = str(creds.dictionary_path)
        c.insert_json5("access_control", json.dumps(trusting_routers(creds.acl(), trusted_routers)))
    c.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    if settings.tls_root_ca:
        tls = {"root_ca_certificate": settings.tls_root_ca}
        if settings.tls_certificate:
            key = "listen" if role == "router" else "connect"
            tls[f"{key}_certificate"] = settings.tls_certificate
            tls[f"{key}_private_key"] = settings.tls_private_key
        c.insert_json5("transport/link/tls", json.dumps(tls))
    for k, v in (extra or {}).items():
        if k != "mode":
            c.insert_json5(k, json.dumps(v))
    return c


def open_session(
    settings: ZenohSettings,
    role: Literal["router", "client"],
    extra: dict[str, Any] | None = None,
    *,
    identity: str = "",
    trusted_routers: Iterable[str] = (),
) -> Any:
    """Open a session (see :func:`zenoh_config`) or raise :class:`BridgeError` naming the
    endpoint and the identity."""
    import zenoh

    config = zenoh_config(settings, role, extra, identity=identity, trusted_routers=trusted_routers)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        what = "listen on" if role == "router" else "connect to"
        who = "" if role == "router" else f" as {identity!r}"
        raise BridgeError(
            f"zenoh: cannot {what} {settings.router_endpoint}{who} ({exc}); is the cell running "
            "(multicup sim-cell), are the endpoint and the credentials "
            f"({settings.credentials_dir}) those of its router?"
        ) from exc


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 right now (for tests, benchmarks and demos)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
