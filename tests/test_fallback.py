import numpy as np

from planner.result import rotation_angle
from planner.single_cup.poses import pose_distance_cost, single_cup

CUPS = np.array([[0.025, 0, 0], [-0.025, 0, 0]])


def test_goal_is_the_highest_affordance_and_cup_lands_on_it() -> None:
    pts = np.array([[0.0, 0, 0.5], [0.1, 0, 0.5], [0.2, 0, 0.5]])
    t = np.radians(20)
    normals = np.array([[0, 0, -1.0], [np.sin(t), 0, -np.cos(t)], [0, 0, -1.0]])
    aff = np.array([0.6, 0.9, 0.7])
    cost = pose_distance_cost(np.zeros(3), np.eye(3), 0.1)
    out = single_cup(pts, normals, aff, CUPS, 10.0, cost)
    assert out is not None and out.goal == 1
    assert out.positions.shape == (72, 3)  # 2 cups x 36 yaws
    for k in range(5):
        r = out.rotations[k]
        cup = r @ CUPS[out.cup[k]] + out.positions[k]
        assert np.allclose(cup, pts[1])
        assert np.allclose(r[:, 2], -normals[1])
    assert np.all(np.diff(out.cost) >= 0)
    expected = np.linalg.norm(out.positions, axis=1) + 0.1 * rotation_angle(
        np.eye(3)[None], out.rotations
    )
    assert np.allclose(out.cost, expected)


def test_points_without_normals_are_skipped() -> None:
    pts = np.array([[0.0, 0, 0.5], [0.1, 0, 0.5]])
    normals = np.array([[0, 0, 0.0], [0, 0, -1.0]])
    cost = pose_distance_cost(np.zeros(3), np.eye(3), 0.1)
    out = single_cup(pts, normals, np.array([1.0, 0.6]), CUPS, 10.0, cost)
    assert out is not None and out.goal == 1
    assert single_cup(pts, np.zeros((2, 3)), np.ones(2), CUPS, 10.0, cost) is None
