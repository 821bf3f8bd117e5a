"""A cell's credentials: one Zenoh user/password identity per component, kept in a per-cell
folder (by default ``$MULTICUP_STATE_DIR/cells/<cell>``, the cell config's
``[zenoh] credentials_dir``)::

    <folder>/                      0700
        secrets/<identity>         0600  the identity's password, one line
        router/usrpwd.txt          0600  the router's dictionary: "identity:password" lines
        router/access_control.json 0600  the router's ACL (robot_bridge/network/cell_acl.py)

Each component reads only its own secret (:meth:`CellCredentials.secret`); the router reads
the dictionary and the ACL. ``multicup cell init`` writes the folder; the simulated cell's
router writes it on its first start when it is missing.
"""

from __future__ import annotations

import fcntl
import json
import os
import secrets
import stat
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot_bridge.errors import BridgeError
from robot_bridge.network.cell_acl import CLIENTS, acl_cells, cell_acl

IDENTITIES = (*CLIENTS, "router")
"""Every identity of a cell: the six client components and the router."""

INIT_HINT = (
    "create the cell's credentials with `multicup cell init` (--cell for another cell config, "
    "--dir for another folder), or start the simulated cell (`multicup sim-cell`), whose "
    "router makes them on its first start"
)


@dataclass(frozen=True)
class InitReport:
    """What :meth:`CellCredentials.init` did: the files it wrote and those it kept."""

    root: Path
    created: tuple[str, ...]
    kept: tuple[str, ...]

    def line(self) -> str:
        made = ", ".join(self.created) or "nothing"
        return f"cell credentials in {self.root}: wrote {made}; kept {len(self.kept)} file(s)"


@dataclass(frozen=True)
class CellCredentials:
    """The credentials folder ``root`` of a cell (see the module docstring)."""

    root: Path

    def secret_path(self, identity: str) -> Path:
        return self.root / "secrets" / identity

    @property
    def dictionary_path(self) -> Path:
        return self.root / "router" / "usrpwd.txt"

    @property
    def acl_path(self) -> Path:
        return self.root / "router" / "access_control.json"

    def files(self) -> list[Path]:
        return [
            *(self.secret_path(i) for i in IDENTITIES),
            self.dictionary_path,
            self.acl_path,
        ]

    def complete(self) -> bool:
        """Whether every file is there (they may still be of another cell: :meth:`cells`)."""
        return all(p.is_file() for p in self.files())

    def secret(self, identity: str) -> str:
        """The password of ``identity``; :class:`BridgeError` saying what to do when it is
        unknown, missing or readable by others."""
        if identity not in IDENTITIES:
            raise BridgeError(
                f"zenoh identity {identity!r}: unknown, expected one of {list(IDENTITIES)}"
            )
        text = _read_private(self.secret_path(identity), f"zenoh identity {identity!r}")
        password = text.strip()
        if not password or ":" in password or "\n" in password:
            raise BridgeError(
                f"zenoh identity {identity!r}: {self.secret_path(identity)} holds no valid "
                f"password (one line, no ':'); rewrite it with `multicup cell init --force`"
            )
        return password

    def acl(self) -> dict[str, Any]:
        """The router's ACL as stored (JSON)."""
        text = _read_private(self.acl_path, "the router's access control")
        try:
            acl = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BridgeError(
                f"the router's access control {self.acl_path}: not JSON ({exc}); rewrite it "
                "with `multicup cell init --force`"
            ) from exc
        if not isinstance(acl, dict) or acl.get("enabled") is not True:
            raise BridgeError(
                f"the router's access control {self.acl_path}: expected an object with "
                '"enabled": true (a router never runs open); rewrite it with `multicup cell '
                "init --force`"
            )
        return acl

    def cells(self) -> set[str]:
        """The cell names the stored ACL covers."""
        return acl_cells(self.acl())

    def init(self, cells: Sequence[str], force: bool = False) -> InitReport:
        """Write what is missing (everything with ``force``): a random password per identity
        (:func:`secrets.token_urlsafe`), the router's dictionary made from them and the ACL
        for ``cells``. Existing secrets are kept, and an existing ACL unless it lacks one of
        ``cells`` (then it is written for its cells and these); the dictionary is rewritten
        when it no longer matches the secrets. Safe to run from several processes
        at once (a lock file)."""
        created: list[str] = []
        kept: list[str] = []
        for d in (self.root, self.root / "secrets", self.root / "router"):
            d.mkdir(parents=True, exist_ok=True)
            os.chmod(d, 0o700)
        with _locked(self.root / ".lock"):
            for identity in IDENTITIES:
                p = self.secret_path(identity)
                if force or not p.is_file():
                    _write_private(p, secrets.token_urlsafe(32) + "\n")
                    created.append(f"secrets/{identity}")
                else:
                    kept.append(f"secrets/{identity}")
            words = "".join(f"{i}:{self.secret(i)}\n" for i in IDENTITIES)
            p = self.dictionary_path
            if force or not p.is_file() or p.read_text() != words:
                _write_private(p, words)
                created.append("router/usrpwd.txt")
            else:
                kept.append("router/usrpwd.txt")
            p = self.acl_path
            covered = set() if force or not p.is_file() else self.cells()
            if force or not p.is_file() or not set(cells) <= covered:
                names = sorted(covered | set(cells))
                _write_private(p, json.dumps(cell_acl(names), indent=1) + "\n")
                created.append("router/access_control.json")
            else:
                kept.append("router/access_control.json")
        return InitReport(self.root, tuple(created), tuple(kept))


def _read_private(p: Path, what: str) -> str:
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise BridgeError(f"{what}: no file at {p}; {INIT_HINT}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise BridgeError(
            f"{what}: {p} is open to other users (mode {stat.S_IMODE(mode):o}), expected 600; "
            f"`chmod 600 {p}` if it is yours, else make new credentials (`multicup cell init "
            "--force`)"
        )
    return p.read_text()


def _write_private(p: Path, text: str) -> None:
    """Write ``text`` to ``p`` as a 0600 file, whole or not at all (another process never
    reads half a secret)."""
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # a leftover of a crashed run keeps its mode otherwise
        os.write(fd, text.encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, p)


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
