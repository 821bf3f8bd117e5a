"""Old module paths, kept for one release: ``planner.compiled_nearest`` and the other flat
modules moved into sub-packages (docs/architecture.md). Importing an old path gives the new
module itself, with a :class:`DeprecationWarning` naming the new path; names that left a module
when it was split are still found on it, with the same warning. Installed by
:mod:`planner` on import; nothing in the project uses an old path.

``planner.io`` is not in the table: it stays a real module, the documented public path of the
file readers (their code is :mod:`planner.sources.files`). ``planner.affordance``,
``planner.contact`` and ``planner.pipeline`` are packages now, of the same names as the modules
they replace: the old modules' names are found on them (:data:`MOVED_NAMES`).

Remove this module, and the ``__getattr__`` lines that call :func:`moved_names`, in the next
release.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Callable
from types import ModuleType
from typing import Any

MOVED_MODULES: dict[str, str] = {
    "planner.affordance_augment": "planner.learn.augment",
    "planner.affordance_data": "planner.learn.data",
    "planner.affordance_eval": "planner.learn.evaluate",
    "planner.affordance_net": "planner.affordance.learned",
    "planner.affordance_real": "planner.learn.real",
    "planner.affordance_topk": "planner.learn.topk",
    "planner.affordance_train": "planner.learn.train",
    "planner.background": "planner.affordance.background",
    "planner.bucket_order": "planner.compute.bucket_order",
    "planner.clustering": "planner.stages.clustering",
    "planner.compiled": "planner.stages.engines_loops",
    "planner.compiled_bound": "planner.stages.normal_bound_loops",
    "planner.compiled_clusters": "planner.stages.clustering_loops",
    "planner.compiled_contact": "planner.contact.loops",
    "planner.compiled_nearest": "planner.stages.normal_check_loops",
    "planner.compiled_normals": "planner.geometry.camera_loops",
    "planner.compiled_scatter": "planner.stages.scatter_loops",
    "planner.compiled_scores": "planner.stages.ranking_loops",
    "planner.contact_check": "planner.contact.check",
    "planner.contact_cylinder": "planner.contact.cylinder",
    "planner.contact_order": "planner.contact.order",
    "planner.contact_seams": "planner.contact.seams",
    "planner.contact_surface": "planner.contact.surface",
    "planner.cube_grid": "planner.compute.cube_grid",
    "planner.engines": "planner.stages.engines",
    "planner.evaluation": "planner.sim.evaluation",
    "planner.experiment": "planner.sim.experiment",
    "planner.fallback": "planner.single_cup.poses",
    "planner.kernels": "planner.stages.kernels",
    "planner.no_multi_reason": "planner.pipeline.no_multi_reason",
    "planner.normal_bound": "planner.stages.normal_bound",
    "planner.normal_check": "planner.stages.normal_check",
    "planner.orientations": "planner.stages.orientations",
    "planner.plan_inputs": "planner.pipeline.inputs",
    "planner.points": "planner.stages.points",
    "planner.ranking": "planner.stages.ranking",
    "planner.run_context": "planner.pipeline.context",
    "planner.scene_folder": "planner.sources.folder",
    "planner.scene_sources": "planner.sources.resolve",
    "planner.scenes": "planner.sim",
    "planner.scenes.bin_items": "planner.sim.bin_items",
    "planner.scenes.bin_sim": "planner.sim.bin_sim",
    "planner.scenes.bins": "planner.sim.bins",
    "planner.scenes.builtin": "planner.sim.builtin",
    "planner.scenes.editing": "planner.sim.editing",
    "planner.scenes.lip_seal": "planner.sim.lip_seal",
    "planner.scenes.primitives": "planner.sim.primitives",
    "planner.scenes.raycast": "planner.sim.raycast",
    "planner.scenes.seal": "planner.sim.lip_seal",
    "planner.scenes.seal_judge": "planner.sim.seal_judge",
    "planner.scenes.sensor_faults": "planner.sim.sensor_faults",
    "planner.scenes.truth_meshes": "planner.sim.truth_meshes",
    "planner.scenes.wrench": "planner.sim.wrench",
    "planner.seal_math": "planner.geometry.seal",
    "planner.short_axes": "planner.compute.short_axes",
    "planner.single_stage": "planner.single_cup.stage",
    "planner.threads": "planner.compute.threads",
    "planner.voxel_grid": "planner.stages.voxel_grid",
}
"""Old module path -> the module it is now (the same object)."""

MOVED_NAMES: dict[str, tuple[str, ...]] = {
    "planner.affordance": ("planner.affordance.analytic",),
    "planner.cli": ("planner.sources.resolve",),
    "planner.contact": (
        "planner.contact.stage",
        "planner.contact.check",
        "planner.contact.order",
        "planner.contact.surface",
        "planner.contact.cylinder",
        "planner.contact.seams",
        "planner.single_cup.goals",
    ),
    "planner.pipeline": (
        "planner.pipeline.context",
        "planner.pipeline.run",
    ),
    "planner.pipeline.inputs": ("planner.single_cup.poses",),
    "planner.scene": ("planner.geometry.validation",),
    "planner.sim": (
        "planner.sim.primitives",
        "planner.sim.builtin",
    ),
    "planner.sources.resolve": ("planner.scene",),
    "planner.stages.engines_loops": (
        "planner.stages.ranking_loops",
        "planner.stages.normal_check_loops",
    ),
    "planner.stages.points": ("planner.geometry.camera",),
    "planner.stages.ranking_loops": ("planner.contact.observe_loops",),
}
"""Module -> where the names it held before the split are now, searched in order: an
attribute missing from the module is looked up there (with a warning)."""

RENAMED: dict[tuple[str, str], str] = {
    ("planner.sim.lip_seal", "truth_affordance"): "lip_seal_map",
}
"""(module, old name) -> the name it has now in that module."""


def _warn(old: str, new: str) -> None:
    warnings.warn(
        f"{old} is now {new}; import it from there ({old} goes in the next release)",
        DeprecationWarning,
        stacklevel=3,
    )


class MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old module path and loads it as the new module object."""

    def __init__(self) -> None:
        self._specs: dict[str, importlib.machinery.ModuleSpec | None] = {}

    def find_spec(
        self, fullname: str, path: Any = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED_MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        new = MOVED_MODULES[spec.name]
        _warn(spec.name, new)
        module = importlib.import_module(new)
        # The import system sets __spec__ on what this returns: exec_module puts it back.
        self._specs[spec.name] = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        name = module.__spec__.name if module.__spec__ is not None else ""
        module.__spec__ = self._specs.pop(name, module.__spec__)


def install() -> None:
    """Put the finder on ``sys.meta_path`` first, so that an old package's submodules
    (``planner.scenes.bins``) are not found again under the new package's path), once."""
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedFinder())


def moved_names(module: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``module``'s names that moved (:data:`MOVED_NAMES`)."""

    def lookup(name: str) -> Any:
        if not name.startswith("__"):
            renamed = RENAMED.get((module, name))
            if renamed is not None:
                _warn(f"{_OLD_PATHS.get(module, module)}.{name}", f"{module}.{renamed}")
                return getattr(sys.modules[module], renamed)
            for home in MOVED_NAMES.get(module, ()):
                value = getattr(importlib.import_module(home), name, _MISSING)
                if value is not _MISSING:
                    _warn(f"{_OLD_PATHS.get(module, module)}.{name}", f"{home}.{name}")
                    return value
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return lookup


_MISSING = object()

_OLD_PATHS = {new: old for old, new in MOVED_MODULES.items() if old != "planner.scenes.seal"}
_OLD_PATHS["planner.sim.lip_seal"] = "planner.scenes.seal"
