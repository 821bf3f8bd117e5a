"""The console's users file: who may log in, with which role, under which salted hash.

A TOML file, by default ``$MULTICUP_STATE_DIR/console-users.toml`` (the state dir the audit
log and the controllers' records use), written by ``multicup console users`` and readable by
its owner only (0600: the hashes are offline-guessable, like ``/etc/shadow``)::

    [users.alice]
    role = "operator"
    password = "scrypt$16384$8$1$<salt, base64>$<hash, base64>"

Passwords are hashed with the standard library's scrypt (memory-hard, a fresh 16-byte salt
each) and compared in constant time. Roles, from least to most: *viewer* looks, *operator*
steers a pick, *engineer* also changes what is planned (see :mod:`console.access.logins`).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import re
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, cast

from planner.errors import ConfigError, MulticupError
from planner.tomlio import read_toml
from robot_bridge.state_dir import default_state_dir

Role = Literal["viewer", "operator", "engineer"]
ROLES: tuple[Role, ...] = ("viewer", "operator", "engineer")
"""Least to most: each role may do what the ones before it may."""

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}")
"""A user name: shown in the console and written into every audit row, so plain characters."""

MIN_PASSWORD = 8
MAX_PASSWORD = 1024  # a bound on what one login makes scrypt hash

# scrypt's cost: ~16 MiB and some tens of ms per hash, so a stolen file is slow to guess and a
# login is still quick. A file may name other costs (read back as written), within bounds.
_N, _R, _P = 2**14, 8, 1
_MAX_N = 2**20
_MAX_MEM = 2**28  # 256 MiB: the most one hash of a file's own cost may take


class UsersError(MulticupError):
    """A users-file operation was refused (unknown or duplicate user, bad name or password)."""


@dataclass(frozen=True)
class User:
    """One user as the file holds it.

    Attributes:
        name: the login name (:data:`NAME_RE`).
        role: one of :data:`ROLES`.
        password_hash: ``scrypt$N$r$p$salt$hash`` (base64 salt and hash).
    """

    name: str
    role: Role
    password_hash: str


def default_users_path() -> Path:
    """``$MULTICUP_STATE_DIR/console-users.toml``, by default
    ``~/.local/state/multicup/console-users.toml``."""
    return default_state_dir() / "console-users.toml"


def role_rank(role: Role) -> int:
    return ROLES.index(role)


def checked_name(name: str) -> str:
    if not NAME_RE.fullmatch(name):
        raise UsersError(
            f"user name {name!r}: expected 1 to 32 letters, digits, '_', '.' or '-', starting "
            "with a letter or digit"
        )
    return name


def checked_role(role: str) -> Role:
    if role not in ROLES:
        raise UsersError(f"role {role!r}: expected one of {', '.join(ROLES)}")
    return cast(Role, role)


def checked_password(password: str) -> str:
    if not MIN_PASSWORD <= len(password) <= MAX_PASSWORD:
        raise UsersError(
            f"password: {len(password)} characters, expected {MIN_PASSWORD} to {MAX_PASSWORD}"
        )
    return password


def hash_password(password: str) -> str:
    """A fresh salted scrypt hash of ``password`` in the file's ``scrypt$...`` form."""
    salt = secrets.token_bytes(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=_N, r=_R, p=_P, dklen=32)
    b64 = base64.b64encode
    return f"scrypt${_N}${_R}${_P}${b64(salt).decode()}${b64(digest).decode()}"


def verify_password(password: str, password_hash: str) -> bool:
    """Whether ``password`` matches ``password_hash``; constant-time in the digest compare.
    A malformed hash never matches (the file is checked on load, so this is only a guard)."""
    if len(password) > MAX_PASSWORD:
        return False
    try:
        kind, n, r, p, salt, digest = password_hash.split("$")
        n_i, r_i, p_i = int(n), int(r), int(p)
        want = base64.b64decode(digest, validate=True)
        if kind != "scrypt" or not (2 <= n_i <= _MAX_N and 1 <= r_i <= 32 and 1 <= p_i <= 16):
            return False
        if 128 * n_i * r_i > _MAX_MEM:
            return False
        got = hashlib.scrypt(
            password.encode(),
            salt=base64.b64decode(salt, validate=True),
            n=n_i,
            r=r_i,
            p=p_i,
            dklen=len(want),
            maxmem=2 * _MAX_MEM,
        )
    except (ValueError, MemoryError):
        return False
    return hmac.compare_digest(got, want)


def _valid_hash(h: str) -> bool:
    parts = h.split("$")
    return len(parts) == 6 and parts[0] == "scrypt" and all(parts[1:])


class UsersFile:
    """The users of one file, and the operations ``multicup console users`` offers; every
    change is written at once by :meth:`save` (atomically, mode 0600)."""

    def __init__(self, path: str | Path, users: dict[str, User] | None = None) -> None:
        self.path = Path(path)
        self.users: dict[str, User] = dict(users or {})

    @classmethod
    def load(cls, path: str | Path) -> UsersFile:
        """Read ``path``. Raises :class:`InputFileError` when it is missing and
        :class:`ConfigError` when it is malformed or readable by other users."""
        p = Path(path)
        if p.is_file():
            mode = stat.S_IMODE(p.stat().st_mode)
            if mode & 0o077:
                raise ConfigError(
                    f"users file {str(p)!r}: mode {mode:04o} lets other users read the password "
                    f"hashes, expected 0600 (run: chmod 600 {p})"
                )
        data = read_toml(p, "users")
        table = data.get("users", {})
        if not isinstance(table, dict):
            raise ConfigError(f"users file {str(p)!r}: 'users' must be a table of users")
        users = {}
        for name, entry in table.items():
            where = f"users file {str(p)!r}, user {name!r}"
            if not NAME_RE.fullmatch(name):
                raise ConfigError(f"{where}: not a valid user name ({NAME_RE.pattern})")
            if not isinstance(entry, dict):
                raise ConfigError(f"{where}: expected a table with role and password")
            role, pw = entry.get("role"), entry.get("password")
            if role not in ROLES:
                raise ConfigError(f"{where}: role {role!r}, expected one of {', '.join(ROLES)}")
            if not isinstance(pw, str) or not _valid_hash(pw):
                raise ConfigError(
                    f"{where}: password must be a 'scrypt$N$r$p$salt$hash' string (set it with "
                    f"`multicup console users passwd {name}`)"
                )
            users[name] = User(name, cast(Role, role), pw)
        return cls(p, users)

    def save(self) -> None:
        """Write the file atomically (a new file renamed over the old), owner-only."""
        self.path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        lines = [
            "# multicup console users: written by `multicup console users`; keep it mode 0600.",
            "# Passwords are salted scrypt hashes; roles: viewer, operator, engineer.",
        ]
        for u in sorted(self.users.values(), key=lambda u: u.name):
            # Names, roles and hashes are plain characters (checked): no TOML escaping needed.
            lines += [
                "",
                f'[users."{u.name}"]',
                f'role = "{u.role}"',
                f'password = "{u.password_hash}"',
            ]
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write("\n".join(lines) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o600)
            os.replace(tmp, self.path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def get(self, name: str) -> User:
        """The user ``name``; raises :class:`UsersError` naming the known ones when absent."""
        user = self.users.get(name)
        if user is None:
            known = ", ".join(sorted(self.users)) or "none"
            raise UsersError(f"user {name!r}: not in {str(self.path)!r} (users: {known})")
        return user

    def add(self, name: str, role: str, password: str) -> User:
        name = checked_name(name)
        if name in self.users:
            raise UsersError(
                f"user {name!r}: already in {str(self.path)!r}; change the password with "
                f"`multicup console users passwd {name}` or remove the user first"
            )
        user = User(name, checked_role(role), hash_password(checked_password(password)))
        self.users[name] = user
        return user

    def set_password(self, name: str, password: str) -> User:
        old = self.get(name)
        user = User(old.name, old.role, hash_password(checked_password(password)))
        self.users[name] = user
        return user

    def remove(self, name: str) -> User:
        user = self.get(name)
        del self.users[name]
        return user
