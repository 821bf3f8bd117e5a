"""Module paths that moved when console/ was split into sub-packages (issue 29), kept
importable for one release.

Importing an old path (``console.operator_session``) gives the module at its new path
(``console.session.operator_session``), the same module object, with a
:class:`DeprecationWarning` that names the new path. Every module kept its file name; the
public paths (``console.cli``, ``console.app``) did not move. :func:`install` is called by
``console/__init__.py``. The loader (and its warning) is the bridge's
(:class:`robot_bridge._moved._AliasLoader`): the console sits on the bridge, and its old paths
read like the bridge's.
"""

from __future__ import annotations

import sys
from importlib.abc import MetaPathFinder
from importlib.machinery import ModuleSpec

from robot_bridge._moved import _AliasLoader

MOVED: dict[str, str] = {
    f"console.{name}": f"console.{package}.{name}"
    for package, names in {
        "access": ("users", "logins", "control", "web_guard", "client_guard", "users_cli"),
        "session": (
            "session_core",
            "session_planning",
            "operator_session",
            "plan_view",
            "scene_loading",
            "worker",
            "service_planner",
            "latest",
            "live",
        ),
        "screen": (
            "panels",
            "layers",
            "geometry",
            "markup",
            "gui_values",
            "explain",
            "login_panel",
        ),
    }.items()
    for name in names
}
"""Old module path -> new module path."""


class _ConsoleFinder(MetaPathFinder):
    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> ModuleSpec | None:
        """A spec for an old console path (its loader is the bridge's), None for the rest."""
        new = MOVED.get(fullname)
        return ModuleSpec(fullname, _AliasLoader(new)) if new else None


def install() -> None:
    """Put the finder first on :data:`sys.meta_path` (once), so that an old path never reaches
    a stale file of an earlier install."""
    if all(type(f) is not _ConsoleFinder for f in sys.meta_path):
        sys.meta_path.insert(0, _ConsoleFinder())
