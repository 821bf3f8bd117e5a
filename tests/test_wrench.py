"""The wrench score (SuctionNet-1Billion's): constructed contacts whose moment arm is known, a
mesh's centre of mass, and a generated bin's map against its seal map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.sim.truth_meshes import mesh_centroid
from planner.sim.wrench import scene_wrench_map, wrench_map, wrench_threshold


def flat_scene(
    offset_m: float, normal: tuple[float, float, float] = (0.0, 0.0, -1.0)
) -> np.ndarray:
    """The wrench score at the centre pixel of a plane 0.5 m below a downward camera, the
    object's centre of mass ``offset_m`` to the side of that pixel's point and 3 cm deep."""
    h = w = 5
    K = np.array([[500.0, 0, 2.0], [0, 500.0, 2.0], [0, 0, 1]])
    depth = np.full((h, w), 0.5)
    normals = np.broadcast_to(np.array(normal), (h, w, 3)).copy()
    obj = np.ones((h, w), np.int32)
    centre = np.array([[offset_m, 0.0, 0.53]])
    # Camera looking down: gravity along +z of the camera frame.
    return wrench_map(depth, K, normals, obj, centre, np.array([0.0, 0.0, 1.0]), 0.01)


def test_a_contact_above_the_centre_of_mass_resists_fully() -> None:
    assert flat_scene(0.0)[2, 2] == pytest.approx(1.0)


def test_the_score_falls_with_the_moment_arm_to_zero_at_the_threshold() -> None:
    limit = wrench_threshold(0.01) / 9.8  # metres of arm for a unit mass: about 7.07 cm
    assert limit == pytest.approx(15.6 * 0.01 * math.pi * math.sqrt(2) / 9.8)
    assert flat_scene(limit / 2)[2, 2] == pytest.approx(0.5, abs=1e-6)
    assert flat_scene(limit * 1.2)[2, 2] == 0.0


def test_no_object_and_no_normal_score_zero() -> None:
    K = np.array([[500.0, 0, 2.0], [0, 500.0, 2.0], [0, 0, 1]])
    depth = np.full((5, 5), 0.5)
    normals = np.zeros((5, 5, 3))
    normals[:, :3] = (0.0, 0.0, -1.0)
    obj = np.ones((5, 5), np.int32)
    obj[0] = 0  # the tote
    obj[1] = -1  # nothing
    out = wrench_map(
        depth, K, normals, obj, np.array([[0.0, 0.0, 0.53]]), np.array([0, 0, 1.0]), 0.01
    )
    assert (out[:2] == 0).all()
    assert (out[2:, 3:] == 0).all()  # no normal there
    assert (out[2:, :3] > 0).all()


def test_mesh_centroid_of_an_offset_box() -> None:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(0.1, 0.2, 0.3)
    v = np.asarray(m.vertices) + np.array([1.0, 2.0, 3.0])
    c = mesh_centroid(v, np.asarray(m.triangles))
    assert c == pytest.approx([1.05, 2.1, 3.15], abs=1e-9)


def test_a_generated_bin_scores_its_objects_only_and_their_middles_highest() -> None:
    from planner.sim.bins import generate_bin

    scene, _ = generate_bin("boxes", 11, width=160, height=120)
    w = scene_wrench_map(scene.truth, scene.K)
    obj = scene.truth["object_id"]
    assert w.shape == obj.shape
    assert (w[obj <= 0] == 0).all()
    assert ((w >= 0) & (w <= 1)).all()
    # Each visible object has some pixel that holds it well (a box's top over its centre).
    labels = [k for k in np.unique(obj) if k > 0 and np.count_nonzero(obj == k) > 30]
    assert labels
    assert all(w[obj == k].max() > 0.8 for k in labels)


def test_suction_targets_are_the_seal_targets_times_the_wrench(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from planner.errors import ConfigError
    from planner.learn.data import load_samples
    from planner.sim.bins import generate_bin

    scene, _ = generate_bin("boxes", 11, width=160, height=120)
    scene.save(tmp_path / "boxes-00011.npz")
    seal = load_samples(tmp_path, tilted_views=1)
    suction = load_samples(tmp_path, tilted_views=1, targets="suction")
    assert [s.name for s in suction] == [scene.name, f"{scene.name}-t0-suction"]
    for a, b in zip(seal, suction, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)  # the same views, other targets
        assert (b.target <= a.target + 1e-6).all()
        assert (b.target < a.target - 0.05).any()
        assert b.target.max() > 0.5
    # The first view's product, pixel by pixel.
    w = scene_wrench_map(scene.truth, scene.K)
    np.testing.assert_allclose(suction[0].target, seal[0].target * w, atol=1e-6)
    with pytest.raises(ConfigError, match="targets 'wrench'"):
        load_samples(tmp_path, targets="wrench")
