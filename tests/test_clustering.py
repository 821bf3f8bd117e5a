import numpy as np

from planner import PlannerConfig, Scene
from planner.stages.clustering import cluster_points
from planner.stages.points import affordable_points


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


def test_pixel_components_number_components_as_scipy_does() -> None:
    """The compiled union-find against scipy's connected components on random masks and depth
    steps: the same component of every node, numbered alike (by each one's lowest node)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from planner.stages.clustering_loops import pixel_components

    for seed in range(5):
        rng = np.random.default_rng(seed)
        mask = rng.random((30, 40)) < 0.6
        depth = (0.5 + 0.02 * rng.integers(0, 3, mask.shape)).astype(np.float32)
        node = np.full(mask.shape, -1, np.int64)
        node[mask] = np.arange(int(mask.sum()))
        got = pixel_components(node, depth, np.float32(0.01), int(mask.sum()))
        edges = []
        for dr, dc in ((0, 1), (1, 0)):
            a, b = node[: 30 - dr, : 40 - dc], node[dr:, dc:]
            da, db = depth[: 30 - dr, : 40 - dc], depth[dr:, dc:]
            ok = (a >= 0) & (b >= 0) & (np.abs(da - db) <= 0.01)
            edges.append((a[ok], b[ok]))
        r = np.concatenate([e[0] for e in edges])
        c = np.concatenate([e[1] for e in edges])
        n = int(mask.sum())
        graph = coo_matrix((np.ones(r.size, np.int8), (r, c)), shape=(n, n))
        _, want = connected_components(graph, directed=False)
        assert got.max() > 5 and np.array_equal(got, want)


def test_node_and_cluster_images_are_the_numpy_scatters() -> None:
    """The compiled node image and label/distance images against numpy's fill and scatter:
    random pixels in row-major order (as the points stage lists them), noise labels left out."""
    from planner.stages.clustering_loops import cluster_images, pixel_nodes

    for seed in range(5):
        rng = np.random.default_rng(seed)
        mask = np.zeros((30, 40), bool)
        mask[5:25, 3:37] = rng.random((20, 34)) < 0.5
        rows, cols = np.nonzero(mask)
        pixels = np.stack([rows, cols], axis=1).astype(np.int64)
        node, r0, c0 = pixel_nodes(pixels)
        (lo_r, lo_c), hi = pixels.min(axis=0), pixels.max(axis=0)
        want = np.full((hi[0] - lo_r + 1, hi[1] - lo_c + 1), -1, np.int64)
        want[rows - lo_r, cols - lo_c] = np.arange(rows.size)
        assert (r0, c0) == (lo_r, lo_c) and np.array_equal(node, want)
        lab = rng.integers(0, 4, rows.size).astype(np.int64)
        dist = rng.random(rows.size)
        labels, distance = cluster_images(pixels, lab, dist, 30, 40)
        want_l, want_d = np.zeros((30, 40), np.int32), np.ones((30, 40), np.float32)
        on = lab > 0
        want_l[rows[on], cols[on]] = lab[on]
        want_d[rows[on], cols[on]] = dist[on]
        assert labels.dtype == np.int32 and distance.dtype == np.float32
        assert np.array_equal(labels, want_l) and np.array_equal(distance, want_d)
