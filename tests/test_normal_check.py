from itertools import pairwise

import numpy as np
from scipy.spatial import cKDTree

from planner.engines import Candidates
from planner.normal_check import check_normals, cup_centers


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
    out = check_normals(cands, centers, approach, tree, normals, 0.005, 15.0, 2, relax=False)
    assert out.candidates.count == 1 and out.candidates.mask.tolist() == [0b011]
    assert out.dropped_normal == 1 and out.dropped_no_contact == 1
    assert out.contact[0].tolist() == [0, 1, -1]


def test_relax_mode_switches_failing_cups_off() -> None:
    cands, centers, approach, tree, normals = setup()
    out = check_normals(cands, centers, approach, tree, normals, 0.005, 15.0, 2, relax=True)
    assert out.candidates.mask.tolist() == [0b011, 0b011]
    assert out.relaxed == 1 and out.dropped_no_contact == 1
    assert out.contact[1].tolist() == [0, 1, -1]


def test_passed_and_failed_cups_are_reported() -> None:
    cands, centers, approach, tree, normals = setup()
    out = check_normals(cands, centers, approach, tree, normals, 0.005, 15.0, 2, relax=False)
    assert out.passed.tolist() == [True, False, False]
    # Candidate 1: cup 2 on the tilted point fails the normal; candidate 2: cup 0 has no contact.
    assert out.cup_failed[1].tolist() == [False, False, True]
    assert out.cup_failed[2].tolist() == [True, False, False]


def test_a_check_in_chunks_is_the_check_of_the_whole(real_scene) -> None:  # type: ignore[no-untyped-def]
    """The pipeline checks many-cup hits in chunks (bounded memory): the merged verdicts,
    survivors, contacts and counts are those of one check over all hits, in both modes."""
    from planner import Gripper, PlannerConfig, plan
    from planner.normal_check import merge_checked

    g = Gripper.load("four_cup")
    r = plan(real_scene, g, PlannerConfig(contact=False))
    a = r.artifacts
    assert a.candidates is not None and a.orientations is not None and a.grid is not None
    cands = a.candidates
    tree = cKDTree(a.points.points)
    rot = a.orientations.rotations[cands.orientation]
    centers = cup_centers(rot, a.grid.centers(cands.cell), g.cup_positions)
    for relax in (False, True):
        args = (tree, a.points.normals, 0.0087, 15.0, 2, relax)
        whole = check_normals(cands, centers, rot[:, :, 2], *args)
        cuts = [0, 1, 977, cands.count // 2, cands.count]
        parts = [
            check_normals(cands.take(slice(i, j)), centers[i:j], rot[i:j, :, 2], *args)
            for i, j in pairwise(cuts)
        ]
        merged = merge_checked(parts, g.n_cups)
        assert whole.candidates.count > 100
        for field in ("orientation", "cell", "mask"):
            assert np.array_equal(
                getattr(merged.candidates, field), getattr(whole.candidates, field)
            )
        for field in ("contact", "passed", "cup_failed"):
            assert np.array_equal(getattr(merged, field), getattr(whole, field))
        counts = ("dropped_no_contact", "dropped_normal", "relaxed")
        assert [getattr(merged, k) for k in counts] == [getattr(whole, k) for k in counts]
