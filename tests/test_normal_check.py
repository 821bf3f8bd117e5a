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
