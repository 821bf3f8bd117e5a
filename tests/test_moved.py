"""robot_bridge/_moved.py and console/_moved.py: every old module path still imports, as the
same module object as its new path, with a DeprecationWarning naming the new path; the public
paths do not warn."""

from __future__ import annotations

import ast
import importlib
import re
import sys
import warnings
from pathlib import Path

import pytest

from console._moved import MOVED as CONSOLE_MOVED
from robot_bridge._moved import MOVED as BRIDGE_MOVED

PACKAGE = Path(__file__).resolve().parents[1] / "robot_bridge"
MOVED = {**BRIDGE_MOVED, **CONSOLE_MOVED}


def _path_of(module: str) -> Path:
    return PACKAGE.parent.joinpath(*module.split(".")).with_suffix(".py")


def test_table_matches_the_tree() -> None:
    for old, new in MOVED.items():
        assert not _path_of(old).exists(), f"{old} is in the table but still a file"
        assert _path_of(new).is_file(), f"{old} points at {new}, which is not a module"


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_is_the_new_module_with_a_warning(old: str) -> None:
    new = importlib.import_module(MOVED[old])
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=re.escape(f"has moved to {MOVED[old]}")) as got:
        module = importlib.import_module(old)
    assert module is new
    assert module.__name__ == MOVED[old]
    moved = [w for w in got if "has moved to" in str(w.message)]
    assert [w.filename for w in moved] == [__file__]  # one warning, pointing at the importer


def test_from_import_of_an_old_path() -> None:
    from robot_bridge.errors import CycleStoppedError

    sys.modules.pop("robot_bridge.pick_sequence", None)
    with pytest.warns(DeprecationWarning, match="robot_bridge.cycle.pick_sequence"):
        from robot_bridge.pick_sequence import CycleStoppedError as OldError
        from robot_bridge.pick_sequence import Sequence
    assert OldError is CycleStoppedError
    assert Sequence is importlib.import_module("robot_bridge.cycle.pick_sequence").Sequence
    from console.session.operator_session import OperatorSession

    sys.modules.pop("console.operator_session", None)
    with pytest.warns(DeprecationWarning, match="console.session.operator_session"):
        from console.operator_session import OperatorSession as Old
    assert Old is OperatorSession


@pytest.mark.parametrize(
    ("module", "name"),
    [
        ("robot_bridge.bridge", "Bridge"),
        ("robot_bridge.audit", "AuditLog"),
        ("robot_bridge.cell_config", "CellConfig"),
        ("robot_bridge.sim", "SimCell"),
        ("console.app", "ConsoleApp"),
        ("console.session.operator_session", "OperatorSession"),
    ],
)
def test_public_paths_are_real_modules(module: str, name: str) -> None:
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        imported = importlib.import_module(module)
    assert imported.__name__ == module and module not in MOVED
    assert isinstance(getattr(imported, name), type)
    assert not [w for w in got if "has moved to" in str(w.message)]


def test_package_names_come_from_new_paths() -> None:
    import console
    import robot_bridge

    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        for package in (robot_bridge, console):
            for name in package.__all__:
                getattr(package, name)
    assert not [w for w in got if "has moved to" in str(w.message)]


def test_nothing_in_the_project_uses_an_old_path() -> None:
    users = []
    for folder in ("planner", "robot_bridge", "console", "tests", "bench", "scripts"):
        for path in sorted((PACKAGE.parent / folder).rglob("*.py")):
            if path == Path(__file__):
                continue
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
                users += [f"{path.name}:{node.lineno} {n}" for n in names if n in MOVED]
    assert not users, "old robot_bridge or console paths in use:\n" + "\n".join(users)


def test_docs_name_no_old_console_path() -> None:
    old = re.compile(r"\bconsole[./](" + "|".join(m.split(".")[1] for m in CONSOLE_MOVED) + r")\b")
    found = [
        f"{path.name}: {m.group(0)}"
        for path in [PACKAGE.parent / "README.md", *sorted((PACKAGE.parent / "docs").glob("*.md"))]
        if path.name != "changelog.md"  # the history names the paths as they were
        for m in old.finditer(path.read_text())
    ]
    assert not found, "old console paths in the docs:\n" + "\n".join(found)
