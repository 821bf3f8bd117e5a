"""The old module paths (planner/_moved.py) still import for one release: the same module
object, the names that left a module when it was split, each with a DeprecationWarning naming
the new path; and nothing in the project uses them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OLD_PATHS = r"""
import importlib, json, warnings
import planner
from planner._moved import MOVED_MODULES

out = {}
for old, new in MOVED_MODULES.items():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    out[old] = {
        "same": module is importlib.import_module(new),
        "spec": module.__spec__.name,
        "warned": [str(w.message) for w in caught if w.category is DeprecationWarning],
    }
names = {}
for old, name, new in [
    ("planner.points", "point_map", "planner.geometry.camera"),
    ("planner.compiled", "greedy_suppress", "planner.stages.ranking_loops"),
    ("planner.compiled", "rotate_add", "planner.stages.normal_check_loops"),
    ("planner.contact", "contact_multi", "planner.contact.stage"),
    ("planner.contact", "contact_fallback", "planner.single_cup.goals"),
    ("planner.contact", "check_contacts", "planner.contact.check"),
    ("planner.pipeline", "plan", "planner.pipeline.run"),
    ("planner.pipeline", "RunContext", "planner.pipeline.context"),
    ("planner.affordance", "analytic_affordance", "planner.affordance.analytic"),
    ("planner.scenes", "builtin_scene", "planner.sim.builtin"),
    ("planner.plan_inputs", "checked_pose", "planner.single_cup.poses"),
]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = getattr(importlib.import_module(old), name)
    names[f"{old}.{name}"] = {
        "same": value is getattr(importlib.import_module(new), name),
        "warned": [str(w.message) for w in caught if w.category is DeprecationWarning],
    }
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    from planner.scenes.seal import truth_affordance
from planner.sim.lip_seal import lip_seal_map
names["truth_affordance"] = {
    "same": truth_affordance is lip_seal_map,
    "warned": [str(w.message) for w in caught if w.category is DeprecationWarning],
}
print(json.dumps({"modules": out, "names": names}))
"""

NO_OLD_PATH = r"""
import importlib, pathlib, warnings
warnings.filterwarnings("error", message=".*goes in the next release", category=DeprecationWarning)
root = pathlib.Path.cwd()
for package in ("planner", "robot_bridge", "console"):
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts[-1] != "__main__":
            importlib.import_module(".".join(parts))
print("ok")
"""


def _run(code: str) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip().splitlines()[-1]


def test_old_module_paths_are_the_new_modules_with_a_warning():
    found = json.loads(_run(OLD_PATHS))
    from planner._moved import MOVED_MODULES

    for old, seen in found["modules"].items():
        new = MOVED_MODULES[old]
        assert seen["same"], f"{old} is not {new}"
        assert seen["spec"] == new, f"{old} changed {new}'s __spec__ to {seen['spec']}"
        assert any(new in w for w in seen["warned"]), f"{old}: {seen['warned']}"
    for old, seen in found["names"].items():
        assert seen["same"], old
        assert len(seen["warned"]) == 1, f"{old}: {seen['warned']}"


def test_the_project_uses_no_old_path():
    assert _run(NO_OLD_PATH) == "ok"


def test_planner_io_is_the_public_path_of_the_file_readers():
    import planner.io
    from planner.sources.files import load_suction_fcn

    assert planner.io.load_suction_fcn is load_suction_fcn
