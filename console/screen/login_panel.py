"""One browser's Login folder: user name, password, Log in; who is logged in and Log out.

Built with ``client.gui``, so only that browser has it: what is typed never reaches another
browser, and a press carries that browser's id. The panel decides nothing: the press goes to
:meth:`console.session.session_core.SessionCore.login` / ``logout`` (through the app's guard, which
shows a refusal), and :meth:`show` writes what the session says back.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from console.access.logins import Login
from console.screen.markup import inert

NOT_LOGGED_IN = (
    "Not logged in: you may look and press **E-STOP**. Log in to steer (take control, "
    "approve, ...)."
)


def login_text(login: Login | None) -> str:
    """The folder's line: who is logged in on this browser, or what a guest may do."""
    if login is None:
        return NOT_LOGGED_IN
    may = {
        "viewer": "may look and press E-STOP",
        "operator": "may take control and pick",
        "engineer": "may take control, pick and change what is planned",
    }[login.role]
    return f"Logged in as **{inert(login.user)}** ({login.role}): {may}."


def _masked(uuid: str) -> str:
    """CSS that draws the password field's characters as dots (viser 1.1.1's text input has
    no password type; Chromium and Safari know ``-webkit-text-security``, and the field is
    cleared after every attempt anyway). The selector finds the row whose label is for that
    input and nothing wider: the row is the only element with the label two levels down."""
    return (
        f'<style>div:has(> div > p > label[for="{uuid}"]) > div:last-child input '
        "{-webkit-text-security: disc;}</style>"
    )


class LoginPanel:
    """The Login folder of one browser (``client``: its viser ClientHandle); ``order``: where
    it sits among the shared widgets. ``on_login(user, password)`` and ``on_logout()`` run on
    the buttons (each through the app's guard)."""

    def __init__(
        self,
        client: Any,
        order: float,
        on_login: Callable[[str, str], None],
        on_logout: Callable[[], None],
    ) -> None:
        g = client.gui
        self.client_id = int(client.client_id)
        self.folder = g.add_folder("Login", order=order)
        with self.folder:
            self.md = g.add_markdown(NOT_LOGGED_IN)
            self.user = g.add_text("User", "")
            self.password = g.add_text("Password", "")
            self.style = g.add_html(_masked(self.password._impl.uuid))
            self.btn_login = g.add_button("Log in", color="green")
            self.btn_logout = g.add_button("Log out", color="gray", visible=False)

        def login(_e: Any) -> None:
            user, password = self.user.value, self.password.value
            # Cleared first: a refused password does not stay on screen either.
            self.password.value = ""
            on_login(user.strip(), password)

        self.btn_login.on_click(login)
        self.btn_logout.on_click(lambda _e: on_logout())

    def show(self, login: Login | None) -> None:
        """Write who is logged in (None: nobody) and which fields apply."""
        self.md.content = login_text(login)
        for w in (self.user, self.password, self.btn_login):
            w.visible = login is None
        self.btn_logout.visible = login is not None
