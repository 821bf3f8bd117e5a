"""The contact stage's refined approach stays within the search's cone (``theta_max_deg`` of the
optical axis): an outside fuzz found refined approaches of 66-76 deg with theta_max 60 and of
0.6-21 deg with theta_max 0 (issue #33). A surface steeper than the cone is approached from the
cone's rim, and the stage's trace counts those candidates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Gripper, PlannerConfig, Scene, plan
from planner.contact.check import check_contacts, into_cone
from planner.contact.surface import ContactParams, ContactView
from planner.sim.primitives import intrinsics

W, H = 320, 240
K = intrinsics(W, H)


def ry(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def plane_depth(tilt_deg: float, z: float) -> np.ndarray:
    """(H, W) depth of a plane through (0, 0, z) whose normal is tilted ``tilt_deg`` about y
    (readings only where the plane lies in front of the camera, up to 3 m)."""
    normal = ry(tilt_deg) @ np.array([0.0, 0.0, -1.0])
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    with np.errstate(divide="ignore"):
        d = normal @ np.array([0.0, 0.0, z]) / (rays @ normal)
    return np.where((d > 0) & (d < 3), d, 0).astype(np.float32)


def theta_deg(rotations: np.ndarray) -> np.ndarray:
    """(C, 3, 3) R -> (C,) degrees between each approach R[:, 2] and the optical axis."""
    return np.degrees(np.arccos(np.clip(rotations[:, 2, 2], -1.0, 1.0)))


def test_into_cone_moves_outside_approaches_onto_the_rim_along_their_meridian() -> None:
    a = np.array(
        [
            ry(66.0)[:, 2],  # outside 60: onto the rim, same azimuth
            ry(30.0)[:, 2],  # inside: unchanged
            [0.0, 0.0, -1.0],  # back at the camera: no meridian, goes along +x's
        ]
    )
    out, moved = into_cone(a, 60.0)
    assert moved.tolist() == [True, False, True]
    np.testing.assert_allclose(out[0], ry(60.0)[:, 2], atol=1e-12)
    np.testing.assert_array_equal(out[1], a[1])
    np.testing.assert_allclose(out[2], ry(60.0)[:, 2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    zero, _ = into_cone(a, 0.0)
    np.testing.assert_allclose(zero, np.tile([0.0, 0.0, 1.0], (3, 1)), atol=1e-12)


@pytest.mark.parametrize(
    ("tilt", "lattice", "theta_max"), [(66.0, 60.0, 60.0), (64.0, 60.0, 60.0), (8.0, 0.0, 0.0)]
)
def test_refined_approach_never_leaves_the_cone(
    two_cup: Gripper, tilt: float, lattice: float, theta_max: float
) -> None:
    depth = plane_depth(tilt, 0.6)
    view = ContactView(depth, K, np.ones(depth.shape, np.int32))
    rot = ry(lattice)[None]
    pos = np.array([[0.0, 0.0, 0.6]]) - 0.002 * rot[:, :, 2]
    act = np.ones((1, two_cup.n_cups), bool)
    params = ContactParams(cup_radius=two_cup.cup_radius, theta_max_deg=theta_max)
    res = check_contacts(rot, pos, act, two_cup.cup_positions, view, params)
    # The cups are tilt - theta_max (<= 8 deg) off their plane: within max_tilt_deg, they stay.
    assert res.count == 1 and res.clamped == 1
    assert theta_deg(res.rotations)[0] <= theta_max + 1e-6
    np.testing.assert_allclose(res.tilt_deg[0], tilt - theta_max, atol=0.05)
    # Without the cone's limit the refinement goes square to the plane, out of the cone.
    free = check_contacts(
        rot,
        pos,
        act,
        two_cup.cup_positions,
        view,
        ContactParams(two_cup.cup_radius, theta_max_deg=90),
    )
    assert free.clamped == 0 and abs(theta_deg(free.rotations)[0] - tilt) < 0.05


@pytest.mark.parametrize(("tilt", "theta_max", "z"), [(64.0, 60.0, 0.6), (5.0, 0.0, 0.3)])
def test_planned_grasps_stay_within_theta_max(
    two_cup: Gripper, tilt: float, theta_max: float, z: float
) -> None:
    depth = plane_depth(tilt, z)
    scene = Scene.from_arrays(depth, K, np.full(depth.shape, 0.9, np.float32))
    result = plan(scene, two_cup, PlannerConfig(theta_max_deg=theta_max))
    assert result.kind == "multi" and result.ranked is not None
    assert theta_deg(result.ranked.rotations).max() <= theta_max + 1e-6
    assert all(theta_deg(g.rotation[None])[0] <= theta_max + 1e-6 for g in result.grasps)
    contact = next(s for s in result.trace if s.name == "contact")
    assert contact.detail["approach_clamped_to_cone"] > 0
