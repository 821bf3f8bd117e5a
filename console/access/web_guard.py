"""Which web pages may open the console's websocket, and TLS for it.

A browser lets any page open a websocket to any address, ``ws://127.0.0.1:8080`` included,
and sends the page's origin with the handshake; only the server can refuse. viser 1.1.1 has no
option for it: its background thread calls ``websockets.asyncio.server.serve(...)`` (in
``viser/infra/_infra.py``, ``start_server``) while ``ViserServer.__init__`` waits for the
server to be up. :func:`guarded_serve` replaces that function for the time of the
construction with one that adds the ``websockets`` library's own ``origins=`` check (a handshake
from another origin is answered HTTP 403 before any GUI message is sent) and, with a
certificate, ``ssl=`` (the page and the websocket are then https / wss). viser's other
arguments pass through untouched, as does its port search (the origins follow the port tried).

Allowed origins: the console's own, ``http(s)://HOST:PORT`` for the bound host (and its
``localhost`` / ``127.0.0.1`` / ``[::1]`` spellings on loopback; the machine's names and
addresses for a wildcard bind such as 0.0.0.0), plus ``--allow-origin URL`` (repeatable).

Behind a reverse proxy (the proxy terminates TLS): bind the console to 127.0.0.1, forward the
proxy's websocket and HTTP traffic to it, and add the public origin the browsers see with
``--allow-origin https://console.example.com``; the console itself needs no certificate then.
"""

from __future__ import annotations

import ipaddress
import socket
import ssl
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from planner.errors import ConfigError

WILDCARD_HOSTS = ("0.0.0.0", "::", "")

# The patch is process-wide: one construction at a time.
_SERVE_LOCK = threading.Lock()


def is_loopback(host: str) -> bool:
    """Whether ``host`` binds to this machine only (127.0.0.0/8, ::1 or localhost)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def checked_origin(url: str) -> str:
    """``url`` as browsers send it in ``Origin``: scheme://host[:port], lower case, no path.
    Raises :class:`ConfigError` for anything else."""
    parts = urlsplit(url.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/"):
        raise ConfigError(
            f"--allow-origin {url!r}: expected an origin such as https://console.example.com "
            "or http://10.0.0.5:8080 (scheme, host and optional port; no path)"
        )
    try:
        port = parts.port
    except ValueError as exc:
        raise ConfigError(f"--allow-origin {url!r}: bad port ({exc})") from exc
    return _origin(parts.scheme, parts.hostname, port)


def _origin(scheme: str, host: str, port: int | None) -> str:
    host = host.lower()
    if ":" in host:  # an IPv6 address is bracketed in a URL
        host = f"[{host.strip('[]')}]"
    default = {"http": 80, "https": 443}[scheme]
    return f"{scheme}://{host}" if port in (None, default) else f"{scheme}://{host}:{port}"


def _names_of(host: str) -> list[str]:
    """The host names a browser may use to reach a console bound to ``host``."""
    if is_loopback(host):
        return [host, "localhost", "127.0.0.1", "::1"]
    if host not in WILDCARD_HOSTS:
        return [host]
    # Bound to every interface: the browser's origin is whichever name or address it used.
    names = ["localhost", "127.0.0.1", "::1", socket.gethostname(), socket.getfqdn()]
    for name in names[3:]:
        try:
            names += [str(a[4][0]) for a in socket.getaddrinfo(name, None)]
        except OSError:
            continue
    return names


@dataclass(frozen=True)
class WebGuard:
    """The websocket's origin policy and TLS.

    Attributes:
        allow_origins: origins allowed besides the console's own (:func:`checked_origin`).
        tls_cert, tls_key: PEM certificate chain and private key; both or neither.
    """

    allow_origins: tuple[str, ...] = ()
    tls_cert: Path | None = None
    tls_key: Path | None = None

    @classmethod
    def from_options(
        cls,
        allow_origins: Sequence[str] = (),
        tls_cert: str | Path | None = None,
        tls_key: str | Path | None = None,
    ) -> WebGuard:
        """From the command line's ``--allow-origin``, ``--tls-cert`` and ``--tls-key``;
        raises :class:`ConfigError` for a bad origin or only one of the two files."""
        if (tls_cert is None) != (tls_key is None):
            raise ConfigError(
                "--tls-cert and --tls-key: found only one, expected both (the certificate "
                "chain and its private key, PEM) or neither"
            )
        return cls(
            tuple(checked_origin(o) for o in allow_origins),
            None if tls_cert is None else Path(tls_cert),
            None if tls_key is None else Path(tls_key),
        )

    @property
    def scheme(self) -> str:
        return "https" if self.tls_cert is not None else "http"

    def origins(self, host: str, port: int) -> list[str | None]:
        """What ``websockets`` is given as ``origins=`` for a server on ``host``:``port``."""
        if port == 0:
            raise ConfigError(
                "port 0: the websocket's origin check needs the port browsers use; choose one"
            )
        own = [_origin(self.scheme, h, port) for h in _names_of(host)]
        allowed: list[str | None] = list(dict.fromkeys([*own, *self.allow_origins]))
        if is_loopback(host):
            # A handshake without Origin comes from a program, never a browser (browsers always
            # send it): on loopback that is a local script or test, which could as well read
            # the state dir; on any other bind the login, not this check, keeps programs out,
            # but there is no reason to accept what no browser sends.
            allowed.append(None)
        return allowed

    def ssl_context(self) -> ssl.SSLContext | None:
        """The server's TLS context (None without a certificate); raises
        :class:`ConfigError` when the files do not load."""
        if self.tls_cert is None or self.tls_key is None:
            return None
        ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        try:
            ctx.load_cert_chain(self.tls_cert, self.tls_key)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError(
                f"--tls-cert {str(self.tls_cert)!r} / --tls-key {str(self.tls_key)!r}: do not "
                f"load ({exc}); expected a PEM certificate chain and its unencrypted private key"
            ) from exc
        return ctx


class GuardNotInstalledError(ConfigError):
    """viser did not call ``websockets.asyncio.server.serve`` as 1.1.1 does: the origin check
    would be missing, so the console does not start."""


@contextmanager
def guarded_serve(guard: WebGuard, host: str, port: int) -> Iterator[None]:
    """While inside, every ``websockets.asyncio.server.serve`` call (viser's) gets
    ``guard``'s ``origins`` for the port it tries and its TLS context. Construct the
    ``viser.ViserServer`` inside: it returns once its server is listening. Raises
    :class:`GuardNotInstalledError` on leaving when no server was started through it (a viser
    that starts its server differently), so that the caller stops that server."""
    import websockets.asyncio.server as ws_server

    ctx = guard.ssl_context()
    guard.origins(host, port)  # errors surface here: raised in viser's thread they would hang it
    calls = []
    with _SERVE_LOCK:
        original = ws_server.serve

        def serve(handler: Any, serve_host: Any, port_tried: int, **kw: Any) -> Any:
            # Runs in viser's server thread: nothing here may raise (viser would wait forever).
            calls.append(port_tried)
            kw["origins"] = guard.origins(host, port_tried)
            if ctx is not None:
                kw["ssl"] = ctx
            return original(handler, serve_host, port_tried, **kw)

        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]
    if not calls:
        raise GuardNotInstalledError(
            "console.access.web_guard: the viser server did not start through "
            "websockets.asyncio.server.serve, so its websocket has no origin check; this guard "
            "is written for viser 1.1.1"
        )
