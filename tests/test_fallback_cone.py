"""The single-cup fallback keeps to the search's approach cone: a steep face that a depth-only
map scores highest (a tote's inner wall) is not approached sideways."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Gripper, PlannerConfig, plan
from planner.geometry.camera import point_map
from planner.scene import Scene
from planner.single_cup.poses import within_cone

K = np.array([[500.0, 0.0, 99.5], [0.0, 500.0, 99.5], [0.0, 0.0, 1.0]])


def _scene() -> Scene:
    """Left: a flat face at 0.6 m, affordance 0.8. Right: a face 70 deg off the optical axis,
    affordance 1.0 (a wall's inner side, as the analytic map scores it)."""
    _, u = np.mgrid[0:200, 0:200].astype(float)
    x_ray = (u - K[0, 2]) / K[0, 0]
    t = math.tan(math.radians(70.0))
    # z = 0.6 + t * x on the right, with x = x_ray * z: z = 0.6 / (1 - t * x_ray).
    steep = 0.6 / np.maximum(1.0 - t * x_ray, 0.2)
    depth = np.where(u < 100, 0.6, steep)
    depth[(u >= 100) & (depth > 1.5)] = 0.0
    # Nothing affordable along the crease, whose smoothed normals lie in between.
    aff = np.where(u < 95, 0.8, np.where(u >= 115, 1.0, 0.0)).astype(np.float32)
    return Scene.from_arrays(depth.astype(np.float32), K, aff, name="steep")


def test_within_cone_is_the_polar_angle_of_the_approach() -> None:
    n = np.array([[0.0, 0.0, -1.0], [math.sin(1.2), 0.0, -math.cos(1.2)], [1.0, 0.0, 0.0]])
    assert within_cone(n, 60.0).tolist() == [True, False, False]  # 0, 69 and 90 deg


@pytest.mark.parametrize("contact", [True, False])
def test_fallback_takes_the_face_within_the_cone(contact: bool) -> None:
    scene = _scene()
    x = point_map(scene.depth, K)[..., 0]
    assert np.isfinite(x).all()
    cfg = PlannerConfig().with_(mode="single", contact=contact)
    best = plan(scene, Gripper.load("two_cup"), cfg).best
    assert best is not None and best.kind == "single"
    tilt = math.degrees(math.acos(float(np.clip(best.approach[2], -1.0, 1.0))))
    assert tilt < 10.0  # the flat face, not the steep one scored higher
