"""The layer rule (docs/architecture.md), from the syntax tree of every module: every import,
at the top, inside functions and under TYPE_CHECKING, relative ones resolved.

* planner < robot_bridge < console: a package never imports one to its right;
* inside planner, a sub-package never imports one above it in :data:`PLANNER_LAYERS`;
* no module imports itself back through others (no circle);
* only planner.sim and planner.learn import mujoco or matplotlib.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "robot_bridge", "console")
PACKAGE_ORDER = {"planner": 0, "robot_bridge": 1, "console": 2}

PLANNER_LAYERS: dict[str, int] = {
    # What every layer may use: the error hierarchy, TOML reading, the old paths' table.
    "planner.errors": 0,
    "planner.tomlio": 0,
    "planner._moved": 0,
    # Threads, column reductions, counting sorts, the cubes of the compiled searches.
    "planner.compute": 1,
    # Pinhole maths, normals, validation and the seal maths: no Scene, no config.
    "planner.geometry": 2,
    # The maps a Scene may carry, from (depth, K): analytic, learned, the support plane.
    "planner.affordance": 3,
    # What callers pass and get: Scene makes its analytic map, so it sits on the maps.
    "planner.config": 4,
    "planner.gripper": 4,
    "planner.scene": 4,
    "planner.scene_npz": 4,
    "planner.result": 4,
    "planner.strict_json": 4,
    # Stages 1-8b, each with its compiled loops beside it.
    "planner.stages": 5,
    # Stage 8c: the contact model.
    "planner.contact": 6,
    # Stage 9: the single-cup fallback (its goal is checked by the contact model).
    "planner.single_cup": 7,
    # plan(): the stages composed.
    "planner.pipeline": 8,
    # The simulation side ([sim] extra): it plans and judges.
    "planner.sim": 9,
    # Where scenes come from; builtin: and generated: name the simulation.
    "planner.sources": 10,
    "planner.io": 10,
    # The learned map's training and evaluation.
    "planner.learn": 11,
    # The planner's commands, and the package's face (plan, Scene, ...).
    "planner.cli": 12,
    "planner": 13,
}
"""Sub-package (or top-level module) -> layer; an import may only go to the same or a lower
layer. The longest matching prefix decides."""

# ---- robot_bridge / console layers (filled by the bridge's refactoring) -------------------
BRIDGE_CONSOLE_LAYERS: dict[str, int] = {
    # robot_bridge sits on the whole planner (its layers start above PLANNER_LAYERS').
    # The foundation: errors, 4x4 maths, the state folder, SQLite, the old paths' table.
    "robot_bridge.errors": 20,
    "robot_bridge.transforms": 20,
    "robot_bridge.state_dir": 20,
    "robot_bridge.sqlite_store": 20,
    "robot_bridge._moved": 20,
    # The contract on the wire: keys, messages, frames, plan messages.
    "robot_bridge.protocol": 21,
    # The cell's configuration and the audit log.
    "robot_bridge.cell_config": 22,
    "robot_bridge.audit": 22,
    # Zenoh the cell's way; kinematics; the exactly-once controller base.
    "robot_bridge.network": 23,
    "robot_bridge.reachability": 23,
    "robot_bridge.controllers": 23,
    # One pick cycle (written against the CycleHost protocol, never the Bridge); the
    # simulated arm, valve and camera.
    "robot_bridge.cycle": 24,
    "robot_bridge.simcell": 24,
    # The bridge, and the simulated cell.
    "robot_bridge.bridge": 25,
    "robot_bridge.sim": 25,
    # The planner as a Zenoh service.
    "robot_bridge.service": 26,
    # The commands, and the package's face (Bridge, SimCell, ... by name).
    "robot_bridge.cli": 27,
    "robot_bridge": 28,
    # console sits on both; its sub-packages are access/ (who may steer), session/ (the
    # operator session, no viser) and screen/ (what is drawn), their modules in layers.
    # Values and guards: no session, no viser; the old paths' table.
    "console._moved": 40,
    "console.headless": 40,
    "console.access": 40,  # users, control, web_guard, client_guard
    "console.session": 40,  # latest, scene_loading
    "console.screen": 40,  # markup, geometry, gui_values
    # The planner thread, the camera feed, the explanations and the 3D layers.
    "console.session.worker": 41,
    "console.session.live": 41,
    "console.screen.explain": 41,
    "console.screen.layers": 41,
    # A plan on screen, the planner service as a planner, who is logged in.
    "console.session.plan_view": 42,
    "console.session.service_planner": 42,
    "console.access.logins": 43,
    # The operator session, in its three layers.
    "console.session.session_core": 44,
    "console.session.session_planning": 45,
    "console.session.operator_session": 46,
    # The screen: widgets, the login folder; the app's names, drawing and wiring; the app.
    "console.screen.panels": 47,
    "console.screen.login_panel": 47,
    "console.app_names": 47,
    "console.app_drawing": 47,
    "console.app_wiring": 47,
    "console.app": 48,
    # The commands, and the package's face.
    "console.access.users_cli": 49,
    "console.cli": 49,
    "console": 50,
}
"""Like :data:`PLANNER_LAYERS`, for robot_bridge's and console's sub-packages or modules."""


def test_every_bridge_and_console_module_has_a_layer():
    missing = [
        n
        for n in MODULES
        if n.startswith(("robot_bridge", "console"))
        and _layer(n, {k: v for k, v in BRIDGE_CONSOLE_LAYERS.items() if "." in k}) is None
        and n not in BRIDGE_CONSOLE_LAYERS
    ]
    assert not missing, f"modules without a layer in BRIDGE_CONSOLE_LAYERS: {missing}"


# ---- end of robot_bridge / console layers --------------------------------------------------

KNOWN_CIRCLES: list[tuple[str, ...]] = []
"""Circles still to break (each a sorted tuple of its modules); empty when none is left."""

HEAVY = ("mujoco", "matplotlib")
HEAVY_ALLOWED = ("planner.sim", "planner.learn")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found[_module_name(path)] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """(imported module, line) for every import of ``name``; ``from a import b`` names
    ``a.b`` when that is a module, else ``a``."""
    is_package = path.name == "__init__.py"
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = name.split(".") if is_package else name.split(".")[:-1]
                package = package[: len(package) - node.level + 1]
                base = ".".join([*package, base] if base else package)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                out.append((full if full in MODULES else base, node.lineno))
    return out


IMPORTS = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str, table: dict[str, int]) -> int | None:
    best = None
    for prefix, rank in table.items():
        if (module == prefix or module.startswith(prefix + ".")) and (
            best is None or len(prefix) > len(best[0])
        ):
            best = (prefix, rank)
    return None if best is None else best[1]


def test_packages_import_only_to_their_left():
    bad = []
    for name, imports in IMPORTS.items():
        mine = PACKAGE_ORDER[name.split(".")[0]]
        for target, line in imports:
            top = target.split(".")[0]
            if top in PACKAGE_ORDER and PACKAGE_ORDER[top] > mine:
                bad.append(f"{name}:{line} imports {target}")
    assert not bad, "imports to a later package:\n" + "\n".join(bad)


def test_no_upward_import_inside_a_package():
    bad = []
    table = {**PLANNER_LAYERS, **BRIDGE_CONSOLE_LAYERS}
    for name, imports in IMPORTS.items():
        mine = _layer(name, table)
        for target, line in imports:
            theirs = _layer(target, table)
            if mine is not None and theirs is not None and theirs > mine:
                bad.append(f"{name}:{line} (layer {mine}) imports {target} (layer {theirs})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_every_planner_module_has_a_layer():
    missing = [n for n in MODULES if n.startswith("planner") and _layer(n, PLANNER_LAYERS) is None]
    assert not missing, f"modules without a layer in PLANNER_LAYERS: {missing}"


def _circles() -> list[tuple[str, ...]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    graph = {
        name: sorted({t for t, _ in imports if t in MODULES and t != name})
        for name, imports in IMPORTS.items()
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[tuple[str, ...]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(tuple(sorted(component)))

    for v in graph:
        if v not in index:
            visit(v)
    return sorted(found)


def test_no_import_circle():
    circles = [c for c in _circles() if c not in KNOWN_CIRCLES]
    assert not circles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_known_circles_still_exist():
    """An entry of KNOWN_CIRCLES that is gone must leave the list."""
    assert set(KNOWN_CIRCLES) <= set(_circles())


def test_only_sim_and_learn_import_mujoco_and_matplotlib():
    bad = []
    for name, imports in IMPORTS.items():
        if name.startswith(HEAVY_ALLOWED):
            continue
        for target, line in imports:
            if target.split(".")[0] in HEAVY:
                bad.append(f"{name}:{line} imports {target}")
    assert not bad, "mujoco or matplotlib outside planner.sim and planner.learn:\n" + "\n".join(bad)


def test_the_console_session_never_imports_viser():
    """The operator session runs without viser (tests, scripts, ``multicup plan``)."""
    bad = [
        f"{name}:{line} imports {target}"
        for name, imports in IMPORTS.items()
        if name.startswith("console.session")
        for target, line in imports
        if target.split(".")[0] == "viser"
    ]
    assert not bad, "viser in console.session:\n" + "\n".join(bad)


def test_the_walk_sees_nested_typing_and_relative_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from planner.sim import bins\n"
        "def f():\n    from .stages import points\n    import mujoco\n"
    )
    seen = {target for target, _ in _imports("planner.probe", probe)}
    assert {"planner.sim.bins", "planner.stages.points", "mujoco"} <= seen
