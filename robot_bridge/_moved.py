"""Module paths that moved when robot_bridge was split into sub-packages (issue 29), kept
importable for one release.

Importing an old path (``robot_bridge.messages``) gives the module at its new path
(``robot_bridge.protocol.messages``), the same module object, with a :class:`DeprecationWarning`
that names the new path. One table and one import hook instead of a stub file per old path;
:func:`install` is called by ``robot_bridge/__init__.py``. The public paths
(``robot_bridge.bridge``, ``robot_bridge.audit``, ``robot_bridge.cell_config``,
``robot_bridge.sim``) did not move.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Sequence
from importlib.abc import Loader, MetaPathFinder
from importlib.machinery import ModuleSpec
from types import FrameType, ModuleType

MOVED: dict[str, str] = {
    f"robot_bridge.{name}": f"robot_bridge.{package}.{name}"
    for package, names in {
        "protocol": ("keys", "wire_fields", "messages", "frames", "plan_messages"),
        "network": ("cell_acl", "cell_credentials", "zenoh_session", "estop", "liveliness"),
        "controllers": ("controller", "command_record"),
        "simcell": ("sim_controller", "sim_arm", "sim_valve", "camera"),
        "cycle": (
            "approval",
            "approval_records",
            "held_cups",
            "cell_inputs",
            "command_query",
            "pick_sequence",
            "safe_state",
            "recovery",
        ),
        "service": ("plan_record", "planner_client", "planner_service"),
    }.items()
    for name in names
}
"""Old module path -> new module path; every module kept its file name."""


class _AliasLoader(Loader):
    """Loads an old path as the module already imported (or now imported) at its new path."""

    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{spec.name} has moved to {self.new}; import it from there "
            "(the old path goes in the next release)",
            DeprecationWarning,
            stacklevel=_importer_level(),
        )
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the module ran once, under its new name."""


class _AliasFinder(MetaPathFinder):
    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        new = MOVED.get(fullname)
        return None if new is None else ModuleSpec(fullname, _AliasLoader(new))


def _importer_level() -> int:
    """The ``stacklevel`` that points a warning raised in :meth:`_AliasLoader.create_module`
    at the code that imported the old path, past the import machinery's frames."""
    level = 2
    frame: FrameType | None = sys._getframe(2)  # 1: create_module, 2: its caller
    while frame is not None and "importlib" in frame.f_code.co_filename:
        if "_bootstrap" not in frame.f_code.co_filename:  # warnings skips those by itself
            level += 1
        frame = frame.f_back
    return level


def install() -> None:
    """Put the alias finder first on :data:`sys.meta_path` (once), so that an old path never
    reaches a stale file of an earlier install."""
    if not any(isinstance(f, _AliasFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _AliasFinder())
