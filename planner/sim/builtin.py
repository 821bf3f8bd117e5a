"""Named scenes the project builds itself (``--scene builtin:NAME``)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from planner.errors import InputFileError
from planner.scene import Scene
from planner.sim.primitives import Box, Cylinder, Primitive, Sphere, render

FLOOR = 0.8


def _ry(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _on_floor(x: float, y: float, height: float) -> tuple[float, float, float]:
    return (x, y, FLOOR - height / 2)


def two_boxes(affordance: str = "truth") -> Scene:
    """Two 40 x 60 mm boxes of equal height side by side along x, centres 50 mm apart (the
    two-cup pitch), 10 mm gap between them."""
    return render(
        [
            Box(_on_floor(-0.025, 0.0, 0.06), (0.04, 0.06, 0.06)),
            Box(_on_floor(0.025, 0.0, 0.06), (0.04, 0.06, 0.06)),
        ],
        affordance=affordance,
        name="two_boxes",
    )


def large_box(affordance: str = "truth") -> Scene:
    """One 200 x 80 mm box, long axis along y."""
    return render(
        [Box(_on_floor(0.0, 0.0, 0.10), (0.08, 0.20, 0.10))],
        affordance=affordance,
        name="large_box",
    )


def tilted_box(affordance: str = "truth") -> Scene:
    """A 120 x 120 mm box whose top is tilted 20 degrees about the y axis."""
    return render(
        [Box((0.0, 0.0, FLOOR - 0.08), (0.12, 0.12, 0.06), rotation=_ry(20.0))],
        affordance=affordance,
        name="tilted_box",
    )


def sphere(affordance: str = "truth") -> Scene:
    """A lone 70 mm ball."""
    return render([Sphere(_on_floor(0.0, 0.0, 0.07), 0.035)], affordance=affordance, name="sphere")


def bin_scene(affordance: str = "truth") -> Scene:
    """A small mixed bin: boxes side by side, a large flat pack, a can and a ball."""
    objects: list[Primitive] = [
        Box(_on_floor(-0.12, -0.06, 0.05), (0.045, 0.07, 0.05)),
        Box(_on_floor(-0.07, -0.06, 0.06), (0.045, 0.07, 0.06)),
        Box(_on_floor(0.06, 0.05, 0.03), (0.16, 0.09, 0.03)),
        Cylinder(_on_floor(0.10, -0.08, 0.10), 0.033, 0.10),
        Sphere(_on_floor(-0.08, 0.08, 0.07), 0.035),
    ]
    return render(objects, width=640, height=480, affordance=affordance, name="bin")


BUILTIN_SCENES: dict[str, Callable[..., Scene]] = {
    "bin": bin_scene,
    "two_boxes": two_boxes,
    "large_box": large_box,
    "tilted_box": tilted_box,
    "sphere": sphere,
}


def builtin_scene(name: str, affordance: str = "truth") -> Scene:
    """A built-in scene by name; see :data:`BUILTIN_SCENES`."""
    if name not in BUILTIN_SCENES:
        raise InputFileError(
            f"built-in scene {name!r}: unknown, expected one of {sorted(BUILTIN_SCENES)}"
        )
    return BUILTIN_SCENES[name](affordance)
