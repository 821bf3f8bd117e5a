"""``multicup console users add|list|remove|passwd`` and who may log in when the console starts.

The users file is :mod:`console.access.users`'s; changes are made under an advisory lock (two
``users add`` at once both land) and a running console sees them at its next action.

When ``multicup console`` starts (:func:`console_logins`):

* ``--dev`` skips logins altogether, and is refused unless the host is loopback;
* on loopback with no users file yet, the file is created with one user, :data:`FIRST_USER`,
  role :data:`FIRST_ROLE`, and a random password printed once on the terminal (this is what
  ``make run`` does on a fresh machine). An engineer, not an operator: whoever can start the
  console on this machine can already edit its state dir, so a smaller role would protect
  nothing and only stop them from choosing a scene;
* any other host needs a users file with at least one user.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import getpass
import os
import secrets
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from console.access.logins import LoginPolicy, Logins
from console.access.users import ROLES, UsersError, UsersFile, default_users_path
from console.access.web_guard import is_loopback
from planner.errors import ConfigError

FIRST_USER = "operator"
FIRST_ROLE = "engineer"


def users_path(arg: str | None) -> Path:
    return Path(arg) if arg else default_users_path()


def console_logins(
    host: str,
    users: str | None,
    dev: bool,
    policy: LoginPolicy,
    out: Callable[[str], None] = print,
) -> Logins:
    """Who may log in to a console on ``host`` (see the module docstring); ``out`` prints the
    first user's password when the file is created."""
    if dev:
        if not is_loopback(host):
            raise ConfigError(
                f"--dev on host {host!r}: refused, --dev skips logins and is only for a console "
                "bound to loopback (127.0.0.1, ::1 or localhost); drop --dev and add users with "
                "`multicup console users add NAME --role operator`"
            )
        return Logins.dev_mode()
    path = users_path(users)
    if not path.exists():
        if not is_loopback(host):
            raise ConfigError(
                f"console on host {host!r}: a users file with at least one user is required, "
                f"found none at {str(path)!r}; add one with `multicup console users add NAME "
                "--role operator` (or name another file with --users), or bind to 127.0.0.1"
            )
        password = secrets.token_urlsafe(12)
        with _locked(path):
            f = UsersFile(path)
            f.add(FIRST_USER, FIRST_ROLE, password)
            f.save()
        out(
            f"multicup console: no users file yet; created {str(path)!r} with user "
            f"{FIRST_USER!r} (role {FIRST_ROLE}), password: {password}\n"
            "  Log in with it in the console's Login folder; this password is not shown again "
            f"(change it: multicup console users passwd {FIRST_USER}; more users: multicup "
            "console users add NAME --role operator)."
        )
        return Logins(f, policy)
    f = UsersFile.load(path)
    if not f.users:
        raise ConfigError(
            f"users file {str(path)!r}: no users, nobody could log in; add one with `multicup "
            f"console users add NAME --role operator --users {path}`"
        )
    return Logins(f, policy)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``<file>.lock`` (beside the file) for a read-change-write."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd = os.open(path.with_name(path.name + ".lock"), os.O_WRONLY | os.O_CREAT, 0o600)
    with os.fdopen(fd, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read_password(args: argparse.Namespace, name: str) -> str:
    """From standard input (``--password-stdin``: its first line) or asked twice on the
    terminal."""
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    if not sys.stdin.isatty():
        raise UsersError(
            "password: no terminal to ask on; pass --password-stdin and write the password to "
            "standard input"
        )
    first = getpass.getpass(f"Password for {name}: ")
    if getpass.getpass("Again: ") != first:
        raise UsersError("password: the two entries differ, nothing changed")
    return first


def _load(path: Path) -> UsersFile:
    return UsersFile.load(path) if path.exists() else UsersFile(path)


def _cmd_add(args: argparse.Namespace) -> int:
    path = users_path(args.users)
    password = _read_password(args, args.name)
    with _locked(path):
        f = _load(path)
        user = f.add(args.name, args.role, password)
        f.save()
    print(f"added {user.name} ({user.role}) to {path}")
    return 0


def _cmd_passwd(args: argparse.Namespace) -> int:
    path = users_path(args.users)
    with _locked(path):
        f = UsersFile.load(path)
        f.get(args.name)  # before asking: an unknown name is said at once
    password = _read_password(args, args.name)
    with _locked(path):
        f = UsersFile.load(path)
        f.set_password(args.name, password)
        f.save()
    print(f"password of {args.name} changed in {path} (their logins end at their next action)")
    return 0


def _cmd_remove(args: argparse.Namespace) -> int:
    path = users_path(args.users)
    with _locked(path):
        f = UsersFile.load(path)
        user = f.remove(args.name)
        f.save()
    print(f"removed {user.name} ({user.role}) from {path} (their logins end at once)")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    path = users_path(args.users)
    if not path.exists():
        print(f"no users file at {path}")
        return 0
    f = UsersFile.load(path)
    print(f"{path}: {len(f.users)} user(s)")
    for u in sorted(f.users.values(), key=lambda u: u.name):
        print(f"  {u.name:<32s} {u.role}")
    return 0


def add_users_parser(console: Any) -> None:
    """``multicup console users ...`` under the ``console`` parser."""
    sub = console.add_subparsers(dest="console_command", metavar="{users}")
    users = sub.add_parser("users", help="manage who may log in to the console, with which role")
    commands = users.add_subparsers(dest="users_command", required=True)
    where = {
        "default": argparse.SUPPRESS,  # the console's own --users, given before `users`, stays
        "metavar": "FILE",
        "help": "the users file (default: $MULTICUP_STATE_DIR/console-users.toml)",
    }
    for name, fn, helptext in (
        ("add", _cmd_add, "add a user (password asked twice, or --password-stdin)"),
        ("passwd", _cmd_passwd, "set a user's password"),
        ("remove", _cmd_remove, "remove a user"),
        ("list", _cmd_list, "list the users and their roles"),
    ):
        c = commands.add_parser(name, help=helptext)
        if name != "list":
            c.add_argument("name", help="the user name")
        if name == "add":
            c.add_argument("--role", required=True, choices=ROLES, help="what the user may do")
        if name in ("add", "passwd"):
            c.add_argument(
                "--password-stdin",
                action="store_true",
                help="read the password from the first line of standard input (scripts)",
            )
        c.add_argument("--users", **where)
        c.set_defaults(func=fn)
