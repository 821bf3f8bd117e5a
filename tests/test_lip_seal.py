"""The ground-truth seal map asks the seal judge's lip model of the true depth: constructed
surfaces give the judge's calibration figures, and on a generated bin the map agrees with the
judge's ray-cast verdicts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.geometry.camera import backproject, point_map
from planner.sim.lip_seal import lip_seal_map

K = np.array([[616.5, 0.0, 319.5], [0.0, 616.5, 239.5], [0.0, 0.0, 1.0]])
H, W = 480, 640


def _plane(normal: np.ndarray, z0: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) and normals (H, W, 3) of the plane n . p = n . (0, 0, z0), n towards the
    camera."""
    n = normal / np.linalg.norm(normal)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    depth = (n[2] * z0) / (rays @ n)
    return depth, np.broadcast_to(n, (H, W, 3)).copy()


def test_flat_face_square_on_seals_fully() -> None:
    depth, normals = _plane(np.array([0.0, 0.0, -1.0]))
    m = lip_seal_map(depth, K, normals, np.ones((H, W), np.int32), 0.01)
    assert m[240, 320] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize(("tilt", "expected"), [(10.0, 0.84), (20.0, 0.48)])
def test_tilted_approach_follows_the_judges_calibration(tilt: float, expected: float) -> None:
    """A flat face approached ``tilt`` degrees off its normal: the lip deforms r tan(tilt)."""
    depth, normals = _plane(np.array([0.0, 0.0, -1.0]))
    t = math.radians(tilt)
    approach = np.array([math.sin(t), 0.0, math.cos(t)])
    m = lip_seal_map(depth, K, normals, np.ones((H, W), np.int32), 0.01, approach)
    assert m[240, 320] == pytest.approx(expected, abs=0.03)


def test_edge_and_second_object_score_zero() -> None:
    """A cup whose rim crosses a face's edge (a 3 cm drop) or reaches a second object scores 0;
    one a little farther in scores 1."""
    depth, normals = _plane(np.array([0.0, 0.0, -1.0]))
    x = point_map(depth, K)[..., 0]
    one = np.ones((H, W), np.int32)
    stepped = np.where(x > 0.0, depth + 0.03, depth)
    m = lip_seal_map(stepped, K, normals, one, 0.01)

    def col(xm: float) -> int:
        return round(K[0, 2] + xm / 0.6 * K[0, 0])

    assert m[240, col(-0.005)] == 0.0 and m[240, col(-0.015)] == pytest.approx(1.0)
    two = np.where(x > 0.0, 2, 1).astype(np.int32)
    m = lip_seal_map(depth, K, normals, two, 0.01)
    assert m[240, col(-0.005)] == 0.0 and m[240, col(0.005)] == 0.0
    assert m[240, col(-0.015)] == pytest.approx(1.0)


def test_sphere_top_scores_its_lip_travel() -> None:
    """On a 30 mm sphere, square to its top, the rim sits R - sqrt(R^2 - r^2) = 1.7 mm below
    the contact plane: exp(-(1.7 / 4.22)^2) = 0.85 (the judge's figure; a flat-footprint score
    called such fruit unsealable)."""
    R, zc = 0.03, 0.63
    v, u = np.mgrid[0:H, 0:W].astype(float)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    c = np.array([0.0, 0.0, zc])
    b = d @ c
    disc = b**2 - (c @ c - R**2)
    t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0.0)), 0.0)
    depth = t * d[..., 2]
    obj = (disc > 0).astype(np.int32)
    p = backproject(v, u, depth, K)
    normals = np.where(obj[..., None] > 0, (p - c) / R, 0.0)
    m = lip_seal_map(depth, K, normals, obj, 0.01)
    expected = math.exp(-(((R - math.sqrt(R**2 - 0.01**2)) / 0.00422) ** 2))
    assert m[240, 320] == pytest.approx(expected, abs=0.03)


def test_map_agrees_with_the_judge_on_a_generated_bin() -> None:
    """At random object pixels of a generated fruit bin, approached along the true normal: the
    map calls a pixel sealing (> 0.5) only where the judge's lip verdict seals too, and agrees
    with it at most pixels (the cylinder, which the map leaves to the planner, set aside)."""
    from planner.sim.bins import generate_bin
    from planner.sim.seal_judge import SealJudge

    scene, _ = generate_bin("fruits", 4, width=320, height=240, n_objects=10)
    t = scene.truth
    obj, depth, normals = t["object_id"], t["depth"], t["normals"]
    m = lip_seal_map(depth, scene.K, normals, obj, 0.01)
    rng = np.random.default_rng(1)
    rows, cols = np.nonzero(obj > 0)
    pick = rng.choice(rows.size, 200, replace=False)
    rows, cols = rows[pick], cols[pick]
    points = backproject(rows, cols, depth[rows, cols].astype(np.float64), scene.K)
    verdicts = SealJudge.from_scene(scene).cups(points, -normals[rows, cols], 0.01)
    lip = np.array([not v.reason.startswith(("cylinder", "cup inside")) for v in verdicts])
    judged = np.array([v.sealed for v in verdicts])
    said = m[rows, cols] > 0.5
    assert lip.sum() > 100
    assert not (said & ~judged & lip).any()
    assert (said == judged)[lip].mean() > 0.8
    assert said.mean() > 0.3  # fruit is graspable under the published model
