import numpy as np

from planner import PlannerConfig, Scene
from planner.clustering import cluster_points
from planner.points import affordable_points


def test_two_boxes_make_two_clusters(scenes: dict[str, Scene]) -> None:
    s = scenes["two_boxes"]
    pts = affordable_points(s, PlannerConfig())
    c = cluster_points(pts, s.depth, PlannerConfig())
    assert c.count == 2
    truth = s.truth["object_id"]
    for label in (1, 2):
        ids = np.unique(truth[c.labels == label])
        assert ids.size == 1 and ids[0] > 0  # each cluster is exactly one object
    assert c.distance[c.labels > 0].max() == 1.0 and c.distance[c.labels > 0].min() >= 0


def test_depth_gap_splits_touching_regions() -> None:
    K = np.array([[600.0, 0, 40], [0, 600.0, 30], [0, 0, 1]])
    d = np.full((60, 80), 0.70, np.float32)
    d[:, 40:] = 0.72  # a 2 cm step between two touching surfaces
    s = Scene.from_arrays(d, K, np.ones_like(d))
    pts = affordable_points(s, PlannerConfig())
    assert cluster_points(pts, d, PlannerConfig()).count == 2
    assert cluster_points(pts, d, PlannerConfig(cluster_depth_gap=0.03)).count == 1


def test_major_axis_and_distance_map(scenes: dict[str, Scene]) -> None:
    s = scenes["large_box"]
    pts = affordable_points(s, PlannerConfig())
    c = cluster_points(pts, s.depth, PlannerConfig())
    assert c.count == 1
    assert abs(c.axis[1][1]) > 0.99  # the box is long along y
    # The distance map is 0 near the centroid and 1 at the farthest point.
    centre_px = np.argwhere(c.labels == 1).mean(axis=0).round().astype(int)
    assert c.distance[tuple(centre_px)] < 0.1


def test_dbscan_option(scenes: dict[str, Scene]) -> None:
    s = scenes["two_boxes"]
    pts = affordable_points(s, PlannerConfig())
    c = cluster_points(pts, s.depth, PlannerConfig(clustering="dbscan", dbscan_eps=0.006))
    assert c.count == 2


def test_small_clusters_are_noise() -> None:
    K = np.array([[600.0, 0, 40], [0, 600.0, 30], [0, 0, 1]])
    d = np.full((60, 80), 0.70, np.float32)
    a = np.zeros_like(d)
    a[10:40, 10:40] = 1
    a[50:53, 60:63] = 1  # 9 pixels
    s = Scene.from_arrays(d, K, a)
    pts = affordable_points(s, PlannerConfig())
    c = cluster_points(pts, d, PlannerConfig())
    assert c.count == 1 and c.size[0] == 9
