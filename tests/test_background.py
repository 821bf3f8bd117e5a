"""The support plane (tote floor) rule of the depth-only affordance: found on generated bins
against their ground truth, never taken from an object, and absent without a camera pose."""

from __future__ import annotations

import numpy as np
import pytest

from planner.affordance.background import support_mask
from planner.geometry.camera import point_map
from planner.scene import Scene, apply_affordance


@pytest.fixture(scope="module")
def bins() -> list[Scene]:
    from planner.sim.bins import generate_bin

    return [
        generate_bin(s, seed, width=320, height=240, n_objects=9)[0]
        for s, seed in (("boxes", 21), ("fruits", 22), ("daily", 23))
    ]


def _true_floor(scene: Scene) -> np.ndarray:
    t = scene.truth
    T = scene.T_world_camera
    assert T is not None
    world = point_map(t["depth"], scene.K) @ T[:3, :3].T + T[:3, 3]
    return (t["object_id"] == 0) & (world[..., 2] < 0.004) & (scene.depth > 0)


def test_support_is_the_tote_floor_of_generated_bins(bins: list[Scene]) -> None:
    for scene in bins:
        m = support_mask(scene.depth, scene.K, scene.T_world_camera)
        floor = _true_floor(scene)
        objects = (scene.truth["object_id"] > 0) & (scene.depth > 0)
        assert floor.sum() > 50, scene.name
        assert m[floor].mean() > 0.9, scene.name
        assert m[objects].mean() < 0.01, scene.name


def test_no_pose_no_mask(bins: list[Scene]) -> None:
    scene = bins[0]
    assert not support_mask(scene.depth, scene.K, None).any()


def test_a_low_box_top_is_not_the_floor() -> None:
    """A wide low box on a floor seen around it: the floor is the support, the box top (a
    quarter of the view, 6 cm up) is not."""
    K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down
    T[2, 3] = 0.7
    depth = np.full((240, 320), 0.7)
    depth[60:180, 80:240] = 0.64  # a 6 cm tall box top
    m = support_mask(depth, K, T)
    assert m[0:40].all() and not m[60:180, 80:240].any()


def test_analytic_map_scores_zero_on_the_floor(bins: list[Scene]) -> None:
    scene = bins[0]
    aff = apply_affordance(scene, "analytic", 0.01).affordance
    floor = _true_floor(scene)
    assert (aff[floor] > 0.5).mean() < 0.05
    objects = (scene.truth["object_id"] > 0) & (scene.depth > 0)
    assert (aff[objects] > 0.5).mean() > 0.2


def test_learned_map_loses_the_floor_too(bins: list[Scene]) -> None:
    scene = bins[0]
    aff = apply_affordance(scene, "learned", 0.01).affordance
    support = support_mask(scene.depth, scene.K, scene.T_world_camera)
    assert support.sum() > 100 and aff[support].max() == 0.0
    objects = (scene.truth["object_id"] > 0) & (scene.depth > 0)
    assert (aff[objects] > 0.5).mean() > 0.1


def test_a_frame_always_gets_the_same_mask(bins: list[Scene]) -> None:
    """Open3D's RANSAC runs in parallel threads; the refit makes the answer the same each call
    (it had differed in a few border pixels, on this small bin from the second call on)."""
    from planner.sim.bins import generate_bin

    small, _ = generate_bin("boxes", 5, n_objects=4, width=160, height=120)
    for s in [small, *bins]:
        first = support_mask(s.depth, s.K, s.T_world_camera)
        for _ in range(5):
            assert np.array_equal(support_mask(s.depth, s.K, s.T_world_camera), first), s.name
