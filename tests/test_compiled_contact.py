"""The compiled disc fit of the contact stage gives the numpy version's answers: on the discs
of the planner's grasps on the real scene, and on random discs there that reach over edges,
holes, two objects and the image border."""

from __future__ import annotations

import numpy as np
import pytest

from planner import Gripper, PlannerConfig, Scene, plan
from planner.contact.cylinder import cylinder_hits
from planner.contact.surface import ContactParams, ContactView, DiscFit, fit_discs
from planner.stages.clustering import cluster_points
from planner.stages.orientations import rotation
from planner.stages.points import affordable_points


def view_of(scene: Scene) -> ContactView:
    cfg = PlannerConfig()
    labels = cluster_points(affordable_points(scene, cfg), scene.depth, cfg).labels
    return ContactView(scene.depth, scene.K, labels)


def poses(
    rng: np.random.Generator,
    K: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    z: np.ndarray,
    max_tilt_deg: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Points at pixels (u, v) and depths z (M,), and random rotations whose approach is
    within ``max_tilt_deg`` of the optical axis: (M, 3) metres, (M, 3, 3)."""
    pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    m = len(z)
    rots = rotation(
        np.radians(rng.uniform(0, 360, m)),
        np.radians(rng.uniform(0, max_tilt_deg, m)),
        np.radians(rng.uniform(0, 360, m)),
    )
    return pts, rots


def assert_same(a: DiscFit, b: DiscFit) -> None:
    for name in DiscFit.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if x.dtype.kind in "iub":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            # inf (too few inliers for the lip model) must agree exactly; numbers to 1e-6 (a
            # micrometre, or a microradian of a normal: a plane through 9 nearly collinear
            # samples at the image border magnifies rounding to 1e-7).
            np.testing.assert_array_equal(np.isinf(x), np.isinf(y), err_msg=name)
            fin = np.isfinite(x)
            np.testing.assert_allclose(x[fin], y[fin], rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("gripper_name", ["two_cup", "four_cup"])
def test_compiled_fit_matches_numpy_on_the_real_scenes_grasps(
    real_scene: Scene, gripper_name: str
) -> None:
    gripper = Gripper.load(gripper_name)
    ranked = plan(real_scene, gripper, PlannerConfig(contact=False)).ranked
    assert ranked is not None and ranked.count >= 20
    rot = ranked.rotations[:40]
    centers = ranked.cup_centers[:40].reshape(-1, 3)
    rots = np.repeat(rot, gripper.n_cups, axis=0)
    view = view_of(real_scene)
    params = ContactParams(cup_radius=gripper.cup_radius)
    for curvature in (False, True):
        got = fit_discs(centers, rots, view, params, curvature)
        assert_same(got, fit_discs(centers, rots, view, params, curvature, compiled=False))
    # Not a vacuous comparison: the discs show surfaces, edges and several objects.
    assert got.inliers.max() > 60 and (got.coverage < 0.95).any()
    assert np.unique(got.label[got.label > 0]).size >= 2


def test_compiled_fit_matches_numpy_on_random_discs(real_scene: Scene) -> None:
    view = view_of(real_scene)
    rng = np.random.default_rng(7)
    depth = view.depth.copy()
    h, w = depth.shape
    for _ in range(60):  # holes: no reading, as at dark or specular spots
        r0, c0 = rng.integers(0, h - 12), rng.integers(0, w - 12)
        depth[r0 : r0 + rng.integers(2, 12), c0 : c0 + rng.integers(2, 12)] = 0.0
    # Labels in tiles (0 on some), so that many discs span two or three of them.
    rows, cols = np.mgrid[0:h, 0:w]
    tiles = ((rows // 23) * 7 + cols // 31) % 5
    view = ContactView(depth, view.K, tiles.astype(np.int32))
    m = 400
    # Centres on pixels (some on the image border or past it), a few millimetres off them.
    v, u = rng.integers(0, h, m), rng.integers(0, w, m)
    u[:20] = rng.choice([0, w - 1], 20)
    u[20:30] = rng.choice([-30, w + 30], 10)
    inside = (u >= 0) & (u < w)
    uc = np.clip(u, 0, w - 1)
    z = np.where(inside & (depth[v, uc] > 0), depth[v, uc], 0.6).astype(np.float64)
    z += rng.normal(0.0, 0.004, m)
    centers, rots = poses(rng, view.K, u, v, z, max_tilt_deg=40.0)
    params = ContactParams(cup_radius=0.01)
    got = fit_discs(centers, rots, view, params)
    assert_same(got, fit_discs(centers, rots, view, params, compiled=False))
    # The cases that matter occur: few inliers, partial lips, two labels under one disc.
    assert (got.inliers < 8).any() and ((got.coverage > 0) & (got.coverage < 1)).any()
    assert (got.foreign > 0).any() and np.isinf(got.deformation).any()


def test_compiled_cylinder_matches_numpy(real_scene: Scene) -> None:
    """Cylinders at random places and tilts over the real scene, with each cup's own floor,
    and the fallback's finer sampling."""
    view = view_of(real_scene)
    rng = np.random.default_rng(3)
    h, w = view.depth.shape
    m = 300
    v, u = rng.integers(0, h, m), rng.integers(0, w, m)
    z = np.where(view.depth[v, u] > 0, view.depth[v, u], 0.7).astype(np.float64)
    base, rots = poses(rng, view.K, u, v, z, max_tilt_deg=50.0)
    floor = rng.uniform(0.002, 0.02, m)
    for detail in (1, 3):
        params = ContactParams(cup_radius=0.01, cylinder_detail=detail)
        got = cylinder_hits(base, rots, floor, view, params)
        np.testing.assert_array_equal(
            got, cylinder_hits(base, rots, floor, view, params, compiled=False)
        )
        # Both outcomes occur: clear cylinders and cylinders into neighbours.
        assert (got == 0).any() and (got >= 2).any()
