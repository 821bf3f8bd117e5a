"""The normal check's bound (planner/stages/normal_bound.py): never rules out a cup that could pass,
rules out cups on faces tilted away, and leaves the check's answers as they are."""

import numpy as np
from check_helpers import same_check
from scipy.spatial import cKDTree

from planner.stages.engines import Candidates
from planner.stages.normal_bound import normal_bound
from planner.stages.normal_bound_loops import may_pass
from planner.stages.normal_check import NormalRule, bin_points, check_normals, check_normals_binned
from planner.stages.orientations import rotation


def _random_cloud(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points in a 10 cm box; normals near a few faces plus noise, some of them zero,
    some not unit length and one NaN; approach axes of random orientations."""
    pts = rng.uniform(-0.05, 0.05, (n, 3))
    faces = rng.normal(size=(3, 3))
    nrm = faces[rng.integers(0, 3, n)] + rng.normal(scale=0.1, size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    odd = rng.random(n)
    nrm[odd < 0.05] = 0.0
    nrm[(odd >= 0.05) & (odd < 0.08)] *= 1.3
    nrm[0] = np.nan
    k = 40
    rots = rotation(rng.uniform(0, 6.3, k), rng.uniform(0, 1.2, k), rng.uniform(0, 6.3, k))
    return pts, nrm, rots


def test_the_bound_never_rules_out_a_centre_with_a_passing_point_near() -> None:
    """Brute force over random clouds and centres: wherever some point within contact_tol
    has -n . a >= cos_tol, the bound must leave that direction open."""
    ruled_out = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        pts, nrm, rots = _random_cloud(rng, int(rng.integers(50, 3000)))
        approaches = rots[:, :, 2]
        for tol, deg in ((0.004, 15.0), (0.01, 40.0), (0.02, 89.9)):
            rule = NormalRule(tol, deg, 1, False)
            bound = normal_bound(pts, nrm, approaches, tol, rule.cos_tol)
            assert bound is not None
            tree = cKDTree(pts)
            centres = rng.uniform(-0.07, 0.07, (400, 3))
            for c, near in zip(centres, tree.query_ball_point(centres, tol), strict=True):
                near = [j for j in near if np.linalg.norm(pts[j] - c) < tol]
                for k in range(len(rots)):
                    good = bool(np.any(-(nrm[near] @ approaches[k]) >= rule.cos_tol))
                    col = int(bound.column[k])
                    open_ = may_pass(c, col, bound.words, bound.lo, bound.dims, bound.cube)
                    assert open_ or not good, (seed, tol, k)
                    ruled_out += not open_
    assert ruled_out > 1000  # the bound is not vacuous


def test_the_bound_rules_out_a_face_tilted_away_and_keeps_one_facing() -> None:
    """A flat grid of points facing the camera: approaching straight down may pass, 40
    degrees off (past normal_tol 15) may not, anywhere on the face."""
    xs = np.arange(-0.05, 0.05, 0.002)
    pts = np.stack(np.meshgrid(xs, xs, [0.5]), axis=-1).reshape(-1, 3)
    nrm = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    rots = rotation(np.zeros(2), np.radians([0.0, 40.0]), np.zeros(2))
    rule = NormalRule(0.0087, 15.0, 1, False)
    bound = normal_bound(pts, nrm, rots[:, :, 2], rule.contact_tol, rule.cos_tol)
    assert bound is not None
    b = (bound.words, bound.lo, bound.dims, bound.cube)
    straight, tilted = (int(bound.column[k]) for k in (0, 1))
    for c in np.random.default_rng(3).uniform([-0.04, -0.04, 0.495], [0.04, 0.04, 0.505], (50, 3)):
        assert may_pass(c, straight, b[0], *b[1:])
        assert not may_pass(c, tilted, b[0], *b[1:])
    # Far from every point, no direction is open.
    assert not may_pass(np.array([0.0, 0.0, 0.6]), straight, b[0], *b[1:])


def test_the_check_with_the_bound_answers_as_the_kd_tree_on_random_clouds() -> None:
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        pts, nrm, rots = _random_cloud(rng, int(rng.integers(20, 2000)))
        cups = rng.uniform(-0.03, 0.03, (int(rng.integers(2, 6)), 3))
        n_c = 600
        cands = Candidates(
            rng.integers(0, len(rots), n_c),
            np.zeros((n_c, 3), np.int64),
            rng.integers(1, 2 ** cups.shape[0], n_c),
        )
        tcp = rng.uniform(-0.06, 0.06, (n_c, 3))
        rot = rots[cands.orientation]
        centers = np.einsum("cij,nj->cni", rot, cups) + tcp[:, None, :]
        for tol, deg, relax in ((0.004, 15.0, False), (0.01, 40.0, True), (0.02, 80.0, False)):
            rule = NormalRule(tol, deg, 1, relax)
            ref = check_normals(cands, centers, rot[:, :, 2], cKDTree(pts), nrm, rule)
            bins = bin_points(pts, tol)
            bound = normal_bound(pts, nrm, rots[:, :, 2], tol, rule.cos_tol)
            assert bins is not None and bound is not None
            got = check_normals_binned(cands, rots, tcp, cups, bins, nrm, rule, bound)
            same_check(got, ref)


def test_the_check_with_the_bound_answers_the_same_on_a_generated_bin() -> None:
    """A boxes bin, where most hits sit on faces tilted away: the bound rules out most cups,
    and the survivors, contacts, verdicts and counts are those of the check without it."""
    from planner import Gripper, PlannerConfig, plan
    from planner.sim.bins import generate_bin

    scene = generate_bin("boxes", 5, camera_height=0.8)[0]
    g = Gripper.load("two_cup")
    r = plan(scene, g, PlannerConfig(contact=False))
    a = r.artifacts
    assert a.candidates is not None and a.orientations is not None and a.grid is not None
    cands, o = a.candidates, a.orientations
    tcp = a.grid.centers(cands.cell)
    bins = bin_points(a.points.points, 0.0087)
    assert bins is not None
    for relax in (False, True):
        rule = NormalRule(0.0087, 15.0, 2, relax)
        bound = normal_bound(
            a.points.points,
            a.points.normals,
            o.rotations[:, :, 2],
            0.0087,
            rule.cos_tol,
            o.direction,
        )
        assert bound is not None
        ref = check_normals_binned(
            cands, o.rotations, tcp, g.cup_positions, bins, a.points.normals, rule
        )
        got = check_normals_binned(
            cands, o.rotations, tcp, g.cup_positions, bins, a.points.normals, rule, bound
        )
        same_check(got, ref)
        assert ref.ruled_out == 0 and got.ruled_out > cands.count // 4
        assert np.array_equal(got.cup_failed, ref.cup_failed)
        # The kernel making each TCP from its cell, as VoxelGrid.centers does: the same.
        framed = check_normals_binned(
            cands,
            o.rotations,
            None,
            g.cup_positions,
            bins,
            a.points.normals,
            rule,
            bound,
            (a.grid.origin, a.grid.voxel_size),
        )
        same_check(framed, got)
        assert np.array_equal(framed.cup_failed, got.cup_failed)


def test_points_spread_too_wide_or_a_small_memory_budget_go_without_the_bound() -> None:
    pts = np.array([[0.0, 0, 0.5], [500.0, 500.0, 500.0]])
    nrm = np.array([[0.0, 0, -1.0], [0.0, 0, -1.0]])
    up = np.array([[0.0, 0, 1.0]])
    assert normal_bound(pts, nrm, up, 0.0087, 0.96) is None
    near = pts.copy()
    near[1] = [0.1, 0.1, 0.6]  # 14 x 14 x 14 cubes of one word: 44 KB with the dilation's copy
    assert normal_bound(near, nrm, up, 0.0087, 0.96) is not None
    assert normal_bound(near, nrm, up, 0.0087, 0.96, max_bytes=30_000) is None
