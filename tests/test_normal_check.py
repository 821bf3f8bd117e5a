from itertools import pairwise

import numpy as np
from check_helpers import same_check
from scipy.spatial import cKDTree

from planner.stages.engines import Candidates
from planner.stages.normal_check import NormalRule, check_normals, cup_centers


def setup() -> tuple[Candidates, np.ndarray, np.ndarray, cKDTree, np.ndarray]:
    # Three surface points: two facing the camera, one tilted 30 degrees.
    pts = np.array([[0.0, 0, 0.5], [0.05, 0, 0.5], [0.10, 0, 0.5]])
    t = np.radians(30)
    normals = np.array([[0, 0, -1.0], [0, 0, -1.0], [np.sin(t), 0, -np.cos(t)]])
    cups = np.array([[-0.025, 0, 0], [0.025, 0, 0], [0.075, 0, 0]])
    rot = np.stack([np.eye(3)] * 3)
    pos = np.array([[0.025, 0, 0.5], [0.025, 0, 0.5], [0.025, 0, 0.52]])
    cands = Candidates(
        np.zeros(3, np.int64), np.zeros((3, 3), np.int64), np.array([0b011, 0b111, 0b011])
    )
    return cands, cup_centers(rot, pos, cups), rot[:, :, 2], cKDTree(pts), normals


def test_remove_mode() -> None:
    cands, centers, approach, tree, normals = setup()
    out = check_normals(cands, centers, approach, tree, normals, NormalRule(0.005, 15.0, 2, False))
    assert out.candidates.count == 1 and out.candidates.mask.tolist() == [0b011]
    assert out.dropped_normal == 1 and out.dropped_no_contact == 1
    assert out.contact[0].tolist() == [0, 1, -1]


def test_relax_mode_switches_failing_cups_off() -> None:
    cands, centers, approach, tree, normals = setup()
    out = check_normals(cands, centers, approach, tree, normals, NormalRule(0.005, 15.0, 2, True))
    assert out.candidates.mask.tolist() == [0b011, 0b011]
    assert out.relaxed == 1 and out.dropped_no_contact == 1
    assert out.contact[1].tolist() == [0, 1, -1]


def test_passed_and_failed_cups_are_reported() -> None:
    cands, centers, approach, tree, normals = setup()
    out = check_normals(cands, centers, approach, tree, normals, NormalRule(0.005, 15.0, 2, False))
    assert out.passed.tolist() == [True, False, False]
    # Candidate 1: cup 2 on the tilted point fails the normal; candidate 2: cup 0 has no contact.
    assert out.cup_failed[1].tolist() == [False, False, True]
    assert out.cup_failed[2].tolist() == [True, False, False]


def test_a_check_in_chunks_is_the_check_of_the_whole(real_scene) -> None:  # type: ignore[no-untyped-def]
    """The pipeline checks many-cup hits in chunks (bounded memory): the merged verdicts,
    survivors, contacts and counts are those of one check over all hits, in both modes."""
    from planner import Gripper, PlannerConfig, plan
    from planner.stages.normal_check import merge_checked

    g = Gripper.load("four_cup")
    r = plan(real_scene, g, PlannerConfig(contact=False))
    a = r.artifacts
    assert a.candidates is not None and a.orientations is not None and a.grid is not None
    cands = a.candidates
    tree = cKDTree(a.points.points)
    rot = a.orientations.rotations[cands.orientation]
    centers = cup_centers(rot, a.grid.centers(cands.cell), g.cup_positions)
    for relax in (False, True):
        args = (tree, a.points.normals, NormalRule(0.0087, 15.0, 2, relax))
        whole = check_normals(cands, centers, rot[:, :, 2], *args)
        cuts = [0, 1, 977, cands.count // 2, cands.count]
        parts = [
            check_normals(cands.take(slice(i, j)), centers[i:j], rot[i:j, :, 2], *args)
            for i, j in pairwise(cuts)
        ]
        merged = merge_checked(parts, g.n_cups)
        assert whole.candidates.count > 100
        same_check(merged, whole)


def test_the_compiled_check_answers_as_the_kd_tree_on_the_real_scene(real_scene) -> None:  # type: ignore[no-untyped-def]
    from planner import Gripper, PlannerConfig, plan
    from planner.stages.normal_check import bin_points, check_normals_binned

    g = Gripper.load("four_cup")
    r = plan(real_scene, g, PlannerConfig(contact=False))
    a = r.artifacts
    assert a.candidates is not None and a.orientations is not None and a.grid is not None
    cands, rots = a.candidates, a.orientations.rotations
    tcp = a.grid.centers(cands.cell)
    centers = cup_centers(rots[cands.orientation], tcp, g.cup_positions)
    tree = cKDTree(a.points.points)
    for relax in (False, True):
        ref = check_normals(
            cands, centers, rots[cands.orientation][:, :, 2], tree, a.points.normals,
            NormalRule(0.0087, 15.0, 2, relax),
        )  # fmt: skip
        bins = bin_points(a.points.points, 0.0087)
        assert bins is not None and bins.cell == 0.0087  # the real scene is not a dense cloud
        got = check_normals_binned(
            cands, rots, tcp, g.cup_positions, bins, a.points.normals,
            NormalRule(0.0087, 15.0, 2, relax),
        )  # fmt: skip
        assert ref.candidates.count > 100
        same_check(got, ref)


def test_the_compiled_check_answers_as_the_kd_tree_on_random_clouds() -> None:
    """Random clouds and candidates around them, several tolerances, both modes."""
    from planner.stages.normal_check import bin_points, check_normals_binned
    from planner.stages.orientations import rotation

    for seed in range(6):
        rng = np.random.default_rng(seed)
        pts = rng.uniform(-0.05, 0.05, (rng.integers(5, 400), 3))
        nrm = rng.normal(size=pts.shape)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm[rng.random(len(nrm)) < 0.1] = 0.0  # unknown normals never pass
        k = 7
        rots = rotation(rng.uniform(0, 6.3, k), rng.uniform(0, 1.0, k), rng.uniform(0, 6.3, k))
        cups = rng.uniform(-0.03, 0.03, (int(rng.integers(2, 6)), 3))
        n_c = 300
        cands = Candidates(
            rng.integers(0, k, n_c),
            np.zeros((n_c, 3), np.int64),
            rng.integers(1, 2 ** cups.shape[0], n_c),
        )
        tcp = rng.uniform(-0.06, 0.06, (n_c, 3))
        centers = cup_centers(rots[cands.orientation], tcp, cups)
        for tol, deg, relax in ((0.004, 40.0, False), (0.01, 60.0, True), (0.02, 80.0, False)):
            ref = check_normals(
                cands, centers, rots[cands.orientation][:, :, 2], cKDTree(pts), nrm,
                NormalRule(tol, deg, 1, relax),
            )  # fmt: skip
            bins = bin_points(pts, tol)
            assert bins is not None
            got = check_normals_binned(
                cands, rots, tcp, cups, bins, nrm, NormalRule(tol, deg, 1, relax)
            )
            same_check(got, ref)


def test_points_too_widely_spread_to_bin_are_left_to_the_kd_tree() -> None:
    from planner.stages.normal_check import bin_points

    pts = np.array([[0.0, 0, 0.5], [5000.0, 5000.0, 5000.0]])
    assert bin_points(pts, 0.001) is None


def test_the_compiled_check_on_a_dense_cloud_bins_finer_and_answers_the_same() -> None:
    from planner.stages import normal_check
    from planner.stages.normal_check import bin_points, check_normals_binned

    rng = np.random.default_rng(11)
    pts = rng.uniform(-0.01, 0.01, (20000, 3))
    nrm = rng.normal(size=pts.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    coarse = normal_check._bin(pts, 0.01)
    assert coarse is not None
    counts = np.diff(coarse.starts)
    assert (counts * counts).sum() > normal_check.DENSE_CUBE_POINTS * len(pts)
    bins = bin_points(pts, 0.01)
    assert bins is not None and bins.cell == 0.005
    rots = np.stack([np.eye(3)] * 3)
    cups = np.array([[0.004, 0, 0], [-0.004, 0, 0]])
    cands = Candidates(rng.integers(0, 3, 500), np.zeros((500, 3), np.int64), np.full(500, 3))
    tcp = rng.uniform(-0.012, 0.012, (500, 3))
    centers = cup_centers(rots[cands.orientation], tcp, cups)
    for relax in (False, True):
        ref = check_normals(
            cands, centers, rots[cands.orientation][:, :, 2], cKDTree(pts), nrm,
            NormalRule(0.01, 60.0, 1, relax),
        )  # fmt: skip
        got = check_normals_binned(
            cands, rots, tcp, cups, bins, nrm, NormalRule(0.01, 60.0, 1, relax)
        )
        assert 0 < ref.candidates.count < 500
        same_check(got, ref)


def test_the_compiled_check_breaks_exact_ties_by_the_lower_point_index() -> None:
    """Points and cup centres on a lattice of 2**-9 m, so that every squared distance is
    exact and ties are everywhere (repeated points, centres midway between points, across
    cubes): the vectorised scan must pick the lowest-index nearest point, as a brute force
    with np.argmin does, and judge its normal, over runs of every length."""
    from planner.stages import normal_check
    from planner.stages.normal_check import bin_points, check_normals_binned

    u = 2.0**-9
    rng = np.random.default_rng(5)
    lattice = rng.integers(0, 12, (60, 3)).astype(np.float64) * u
    pts = lattice[rng.integers(0, len(lattice), 400)]  # many exact repeats
    nrm = np.zeros((len(pts), 3))
    nrm[:, 2] = np.where(rng.random(len(pts)) < 0.5, -1.0, 1.0)  # facing or away
    tol = 3.5 * u  # squared: 12.25 u^2, never equal to a lattice distance
    n_c = 3000
    cups = np.array([[0.0, 0, 0], [2 * u, 0, 0], [0, 3 * u, u]])
    tcp = rng.integers(-2, 14, (n_c, 3)).astype(np.float64) * u
    cands = Candidates(np.zeros(n_c, np.int64), np.zeros((n_c, 3), np.int64),
                       rng.integers(1, 8, n_c))  # fmt: skip
    rots = np.eye(3)[None]
    rule = NormalRule(tol, 15.0, 1, False)
    centers = cup_centers(rots[cands.orientation], tcp, cups)
    d2 = ((centers[:, :, None, :] - pts[None, None]) ** 2).sum(axis=-1)  # (C, n, N), exact
    nearest = np.argmin(d2, axis=-1)  # the first, i.e. lowest index, of a tie
    touching = np.take_along_axis(d2, nearest[..., None], -1)[..., 0] < tol * tol
    good = touching & (-nrm[nearest][..., 2] >= rule.cos_tol)
    active = ((cands.mask[:, None] >> np.arange(3)) & 1).astype(bool)
    passed = (good | ~active).all(axis=1)
    ties = (d2 == np.take_along_axis(d2, nearest[..., None], -1)).sum(axis=-1) > 1
    assert (ties & touching & active).sum() > 500  # the case is exercised
    # The answer must not depend on the cubes: those bin_points picks, half and 1.5 times.
    for bins in (
        bin_points(pts, tol),
        normal_check._bin(pts, tol / 2),
        normal_check._bin(pts, 1.5 * tol),
    ):
        assert bins is not None
        got = check_normals_binned(cands, rots, tcp, cups, bins, nrm, rule)
        assert np.array_equal(got.passed, passed)
        assert np.array_equal(got.contact, np.where(active, nearest, -1)[passed])
