"""Who is logged in on which browser, until when, and what their role lets them do.

A login belongs to one browser connection (viser's client id): a reload or a second tab
logs in again. It ends when the browser logs out or disconnects, after ``idle_s`` without a
steering action, after ``lifetime_s`` whatever the activity, or when the users file no longer
has that user with that role and password. :class:`~console.session.session_core.SessionCore` asks
:meth:`Logins.require` before every steering action (the check is server-side: the widgets
are shared by every browser and prove nothing) and ends expired logins, releasing their
control, through :meth:`Logins.expire`.

What each role may do (``require(client, action, role)`` names the least role):

* anyone who sees the page, logged in or not: look, toggle layers, press E-STOP;
* *operator*: take control, select, re-plan, approve, reject, auto mode, place or release a
  held part, acknowledge a recovery, release the e-stop;
* *engineer*: also the scene, an upload, the gripper, the affordance map and the planner
  parameters.

:data:`~console.session.plan_view.LOCAL` (the console process's own operator: scripts, tests) needs
no login. A console made with :meth:`Logins.dev_mode` (``multicup console --dev``, loopback only)
asks no browser to log in and lets each steer as an engineer would.

Failed logins are limited per browser and for the whole console (a new connection is a new
client id, so the per-browser limit alone would not slow a script down); the answer is the
same whether the user exists or not, and an unknown user costs the same scrypt hash.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from console.access.control import ControlError
from console.access.users import (
    NAME_RE,
    Role,
    User,
    UsersFile,
    hash_password,
    role_rank,
    verify_password,
)
from console.session.plan_view import LOCAL, session_name
from planner.errors import ConfigError

_MAX_TRACKED = 1024
"""Browsers whose failures or ended login are remembered (oldest forgotten first)."""


class AccessError(ControlError):
    """A browser's login does not allow the action: not logged in, expired, or a role that
    may not. A :class:`~console.access.control.ControlError`, so every caller that shows a control
    refusal shows this one too."""


class LoginRefusedError(AccessError):
    """A login attempt failed. ``reason`` is what the audit records ("wrong user name or
    password", "rate limited"); the message is what the browser sees."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class LoginPolicy:
    """How long logins last and how fast failures may come.

    Attributes:
        idle_s: a login ends after this long without a steering action (seconds).
        lifetime_s: and after this long whatever the activity (seconds).
        max_failures: failed logins one browser may make per ``failure_window_s``.
        max_failures_all: failed logins all browsers together may make per window.
        failure_window_s: the window of both limits (seconds).
    """

    idle_s: float = 15 * 60.0
    lifetime_s: float = 12 * 3600.0
    max_failures: int = 5
    max_failures_all: int = 30
    failure_window_s: float = 60.0

    def __post_init__(self) -> None:
        for name in ("idle_s", "lifetime_s", "failure_window_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"login policy {name}: found {v!r}, expected seconds > 0")
        for name in ("max_failures", "max_failures_all"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"login policy {name}: found {v!r}, expected an integer >= 1")


@dataclass(frozen=True)
class Login:
    """One browser's login.

    Attributes:
        user, role: who logged in, with the role the users file gave them.
        client: the browser (viser client id).
        since, last: when they logged in and last steered (the policy clock's seconds).
        password_hash: the hash they logged in against: a changed password ends the login.
    """

    user: str
    role: Role
    client: int
    since: float
    last: float
    password_hash: str = field(repr=False)

    @property
    def session_name(self) -> str:
        """What the audit records for this browser's actions: ``alice (operator) browser-3``."""
        return f"{self.user} ({self.role}) {session_name(self.client)}"


def _duration(s: float) -> str:
    """``s`` seconds as a person reads it: "12 h", "15 min", "30 s"."""
    if s >= 3600:
        return f"{s / 3600:.3g} h"
    return f"{s / 60:.3g} min" if s >= 60 else f"{s:.3g} s"


def _needed(role: Role) -> str:
    return "an engineer" if role == "engineer" else "an operator or engineer"


class Logins:
    """The console's logins (thread-safe). ``users``: the users file (re-read when it changes
    on disk, so ``multicup console users`` applies to a running console at the next action);
    None: nobody can log in, every browser may only look. ``clock``: seconds, monotonic."""

    def __init__(
        self,
        users: UsersFile | None,
        policy: LoginPolicy | None = None,
        clock: Callable[[], float] = time.monotonic,
        dev: bool = False,
    ) -> None:
        self.policy = policy or LoginPolicy()
        self.dev = dev
        self._file = users
        self._users: dict[str, User] = dict(users.users) if users is not None else {}
        self._stamp: tuple[int, int, int] | None = None
        self._clock = clock
        self._lock = threading.Lock()
        self._logins: dict[int, Login] = {}
        self._ended: OrderedDict[int, str] = OrderedDict()
        self._failures: OrderedDict[int, deque[float]] = OrderedDict()
        self._all_failures: deque[float] = deque(maxlen=self.policy.max_failures_all)
        self._dummy_hash: str | None = None

    @classmethod
    def dev_mode(cls) -> Logins:
        """No login: every browser steers as an engineer (``multicup console --dev``)."""
        return cls(None, dev=True)

    # -- the users file -----------------------------------------------------------------------
    def _table(self) -> dict[str, User]:
        """The users now: the file re-read when its stamp changed; a file that disappeared
        leaves nobody; a file that no longer parses keeps the last good table (the console
        keeps running; ``multicup console users list`` says what is wrong with it)."""
        f = self._file
        if f is None:
            return self._users
        try:
            st = os.stat(f.path)
        except OSError:
            if self._stamp is not None:
                self._users = {}
            return self._users
        stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        if stamp != self._stamp:
            try:
                self._users = UsersFile.load(f.path).users
            except Exception:
                return self._users
            self._stamp = stamp
        return self._users

    @property
    def user_count(self) -> int:
        with self._lock:
            return len(self._table())

    # -- logging in and out -------------------------------------------------------------------
    def login(self, client: int, name: str, password: str) -> tuple[Login, Login | None]:
        """Log ``client`` in; returns the new login and the one it replaced (or None).

        Raises :class:`LoginRefusedError` for a wrong name or password (the same words either way)
        or too many failures, :class:`AccessError` where no login is needed."""
        if self.dev:
            raise AccessError("login: not needed, this console runs with --dev (no logins)")
        if client == LOCAL:
            raise AccessError("login: not needed for the console's own operator")
        now = self._clock()
        with self._lock:
            wait = self._rate_limited(client, now)
            if wait:
                raise LoginRefusedError(wait, "rate limited")
            # Counted as a failure until the password is verified, so that attempts running at
            # once cannot get past the limit; a success takes it back.
            mine = self._failures.setdefault(client, deque(maxlen=self.policy.max_failures))
            self._failures.move_to_end(client)
            while len(self._failures) > _MAX_TRACKED:
                self._failures.popitem(last=False)
            mine.append(now)
            self._all_failures.append(now)
            user = self._table().get(name) if NAME_RE.fullmatch(name) else None
            if self._dummy_hash is None:
                self._dummy_hash = hash_password("not a password of anyone")
            against = user.password_hash if user is not None else self._dummy_hash
        # scrypt outside the lock: other browsers' actions are not held up by a login.
        ok = verify_password(password, against) and user is not None
        with self._lock:
            if not ok:
                raise LoginRefusedError(
                    "login: refused, wrong user name or password", "wrong password"
                )
            assert user is not None
            _remove(mine, now)
            _remove(self._all_failures, now)
            new = Login(user.name, user.role, client, now, now, user.password_hash)
            old = self._logins.get(client)
            self._logins[client] = new
            self._ended.pop(client, None)
            return new, old

    def _rate_limited(self, client: int, now: float) -> str:
        """The refusal when a limit is reached ("" when not); under the lock."""
        window = self.policy.failure_window_s
        for times, limit, where in (
            (self._failures.get(client), self.policy.max_failures, "from this browser"),
            (self._all_failures, self.policy.max_failures_all, "on this console"),
        ):
            if times is not None and len(times) >= limit and now - times[0] < window:
                wait = math.ceil(window - (now - times[0]))
                return (
                    f"login: refused, {limit} failed logins {where} in the last "
                    f"{window:g} s; wait {wait} s"
                )
        return ""

    def logout(self, client: int) -> Login | None:
        """End ``client``'s login (None if it had none)."""
        with self._lock:
            return self._logins.pop(client, None)

    def forget(self, client: int) -> Login | None:
        """The browser disconnected: its login ends and nothing about it is kept (client
        ids are never reused; the console-wide failure limit still counts its failures)."""
        with self._lock:
            self._ended.pop(client, None)
            self._failures.pop(client, None)
            return self._logins.pop(client, None)

    def expire(self) -> list[tuple[Login, str]]:
        """End every login past its idle time or lifetime or no longer in the users file;
        returns each with why (e.g. "the login of 'alice' expired after 15 min idle")."""
        now = self._clock()
        out = []
        with self._lock:
            table = self._table()
            for client, login in list(self._logins.items()):
                why = self._why_over(login, now, table)
                if why:
                    del self._logins[client]
                    self._ended[client] = why
                    self._ended.move_to_end(client)
                    out.append((login, why))
            while len(self._ended) > _MAX_TRACKED:
                self._ended.popitem(last=False)
        return out

    def _why_over(self, login: Login, now: float, table: dict[str, User]) -> str:
        p, who = self.policy, f"the login of '{login.user}'"
        if now - login.since > p.lifetime_s:
            return f"{who} expired after {_duration(p.lifetime_s)}"
        if now - login.last > p.idle_s:
            return f"{who} expired after {_duration(p.idle_s)} without a steering action"
        user = table.get(login.user)
        if user is None:
            return f"{who} ended: the user was removed from the users file"
        if user.role != login.role or user.password_hash != login.password_hash:
            return f"{who} ended: the user's role or password changed"
        return ""

    # -- what a browser may do ----------------------------------------------------------------
    def require(self, client: int, action: str, role: Role) -> None:
        """Raise :class:`AccessError` unless ``client`` is logged in with ``role`` or a higher
        one (``action`` names what was refused); a steering action keeps the login alive."""
        if self.dev or client == LOCAL:
            return
        now = self._clock()
        with self._lock:
            login = self._logins.get(client)
            why = "" if login is None else self._why_over(login, now, self._table())
            if login is None or why:
                ended = why or self._ended.get(client)
                if ended:
                    raise AccessError(f"{action}: refused, {ended}; log in again")
                raise AccessError(
                    f"{action}: refused, this browser is not logged in; {_needed(role)} must "
                    "log in (the Login folder)"
                )
            if role_rank(login.role) < role_rank(role):
                may = "may only look" if login.role == "viewer" else "may not"
                raise AccessError(
                    f"{action}: refused, {login.role} '{login.user}' {may}; {_needed(role)} "
                    "must log in"
                )
            self._logins[client] = replace(login, last=now)

    def allows(self, client: int, role: Role) -> bool:
        """Whether ``client`` may act with ``role`` now (no refusal, no activity recorded)."""
        if self.dev or client == LOCAL:
            return True
        now = self._clock()
        with self._lock:
            login = self._logins.get(client)
            if login is None or self._why_over(login, now, self._table()):
                return False
            return role_rank(login.role) >= role_rank(role)

    def current(self, client: int) -> Login | None:
        with self._lock:
            return self._logins.get(client)

    def session_name(self, client: int) -> str:
        """What the audit records for ``client``: ``alice (operator) browser-3`` when logged in,
        ``browser-3`` when not (or in dev mode), ``console`` for :data:`LOCAL`."""
        with self._lock:
            login = self._logins.get(client)
        return login.session_name if login is not None else session_name(client)


def _remove(times: deque[float], t: float) -> None:
    try:
        times.remove(t)
    except ValueError:  # already pushed out by newer failures
        pass
