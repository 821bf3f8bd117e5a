import numpy as np

from planner import PlannerConfig, Scene
from planner.geometry.camera import image_normals, open3d_normals, point_map, project
from planner.stages.points import affordable_points

K = np.array([[600.0, 0, 80], [0, 600.0, 60], [0, 0, 1]])


def plane_depth(tilt_deg: float) -> np.ndarray:
    """Depth of the plane through (0, 0, 0.6) with normal tilted about the y axis."""
    a = np.radians(tilt_deg)
    n = np.array([np.sin(a), 0.0, -np.cos(a)])
    v, u = np.mgrid[0:120, 0:160]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    t = (n @ np.array([0, 0, 0.6])) / (rays @ n)
    return (rays[..., 2] * t).astype(np.float32)


def test_back_projection_round_trip() -> None:
    d = plane_depth(0)
    p = point_map(d, K)
    uv = project(p, K)
    v, u = np.mgrid[0:120, 0:160]
    assert np.allclose(uv[..., 0], u) and np.allclose(uv[..., 1], v)


def test_image_normals_face_the_camera() -> None:
    for tilt in (0.0, 20.0, -35.0):
        n = image_normals(plane_depth(tilt), K)
        inner = n[5:-5, 5:-5].reshape(-1, 3)
        a = np.radians(tilt)
        expected = np.array([np.sin(a), 0.0, -np.cos(a)])
        assert np.all(inner @ expected > np.cos(np.radians(0.5)))
    assert np.all(image_normals(plane_depth(0), K)[..., 2] <= 0)


def test_missing_readings_leave_no_normal() -> None:
    d = plane_depth(10)
    d[50:55, 70:75] = 0
    n = image_normals(d, K)
    assert np.all(n[52, 72] == 0)
    assert np.all(n[49, 72] == 0)  # its neighbour below has no reading
    assert np.linalg.norm(n[40, 72]) > 0.99


def test_open3d_normals_agree_with_image_normals() -> None:
    d = plane_depth(25)
    scene = Scene.from_arrays(d, K, np.ones_like(d))
    img = affordable_points(scene, PlannerConfig())
    o3d = affordable_points(scene, PlannerConfig(normals="open3d"))
    assert np.allclose(img.points, o3d.points)
    ok = np.linalg.norm(img.normals, axis=1) > 0
    cos = np.einsum("ij,ij->i", img.normals[ok], o3d.normals[ok])
    assert np.median(cos) > np.cos(np.radians(1.0))
    n = open3d_normals(o3d.points)
    assert np.all(np.einsum("ij,ij->i", n, o3d.points) < 0)  # towards the camera


def test_affordance_threshold_selects_points() -> None:
    d = plane_depth(0)
    a = np.zeros_like(d)
    a[:, :80] = 0.8
    a[:, 80:100] = 0.5  # not above the threshold
    pts = affordable_points(Scene.from_arrays(d, K, a), PlannerConfig())
    assert pts.count == 120 * 80
    assert np.all(pts.pixels[:, 1] < 80)
    pts0 = affordable_points(Scene.from_arrays(d, K, a), PlannerConfig(affordance_threshold=0.0))
    assert pts0.count == 120 * 100


def test_normals_are_the_cross_product_of_central_differences() -> None:
    """The compiled per-pixel normals against the definition, on a noisy, holey depth image:
    n = (P(r, c+1) - P(r, c-1)) x (P(r+1, c) - P(r-1, c)), unit, towards the camera; zero where
    a pixel or one of its four neighbours has no reading or at the border."""
    from planner.geometry.camera import backproject, normals_at

    rng = np.random.default_rng(4)
    depth = (0.7 + 0.05 * rng.random((40, 50))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    K = np.array([[600.0, 0.0, 25.0], [0.0, 600.0, 20.0], [0.0, 0.0, 1.0]])
    rows, cols = np.nonzero(depth > 0)
    got = normals_at(depth, K, rows, cols, 0.0)
    d = depth.astype(np.float64)
    for (r, c), n in zip(zip(rows, cols, strict=True), got, strict=True):
        inner = 0 < r < 39 and 0 < c < 49
        near = inner and min(d[r, c - 1], d[r, c + 1], d[r - 1, c], d[r + 1, c]) > 0
        if not near:
            assert np.all(n == 0)
            continue
        p = lambda rr, cc: backproject(float(rr), float(cc), d[rr, cc], K)  # noqa: E731
        want = np.cross(p(r, c + 1) - p(r, c - 1), p(r + 1, c) - p(r - 1, c))
        want /= np.linalg.norm(want)
        want *= -1.0 if want @ p(r, c) > 0 else 1.0
        np.testing.assert_allclose(n, want, atol=1e-12)


def test_smoothed_normals_are_the_normals_of_the_smoothed_depth() -> None:
    """With smoothing, each normal divides the smoothed depth by the smoothed weights only at
    the pixels it reads: the same normals, bit for bit, as those of the whole smoothed image
    (normalised convolution: Gaussian of the depth with holes as 0, over the Gaussian of the
    reading mask)."""
    from scipy import ndimage

    from planner.geometry.camera import normals_at

    rng = np.random.default_rng(5)
    depth = (0.6 + 0.03 * rng.random((48, 64))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.15] = 0.0
    depth[0, :] = depth[-1, :] = 0.7  # readings on every border: the crop is the whole image
    depth[:, 0] = depth[:, -1] = 0.7
    K = np.array([[580.0, 0.0, 32.0], [0.0, 585.0, 24.0], [0.0, 0.0, 1.0]])
    rows, cols = np.nonzero(depth > 0)
    d = depth.astype(np.float64)
    valid = d > 0
    num = ndimage.gaussian_filter(np.where(valid, d, 0.0), 1.5, truncate=2.5)
    den = ndimage.gaussian_filter(valid.astype(np.float64), 1.5, truncate=2.5)
    smoothed = np.where(valid, num / np.maximum(den, 1e-12), 0.0)
    got = normals_at(depth, K, rows, cols, 1.5)
    assert np.count_nonzero(np.abs(got).sum(axis=1)) > 0.4 * rows.size
    assert np.array_equal(got, normals_at(smoothed, K, rows, cols, 0.0))


def test_affordable_points_are_the_back_projected_pixels() -> None:
    """The compiled back-projection against :func:`backproject` of numpy's pixel lists, on an
    image with holes, a skewed camera and a float32 depth: the same points, rows and columns."""
    from planner.geometry.camera import backproject

    rng = np.random.default_rng(6)
    depth = (0.5 + 0.3 * rng.random((36, 52))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    aff = rng.random(depth.shape)
    K = np.array([[590.0, 1.5, 25.3], [0.0, 587.0, 17.9], [0.0, 0.0, 1.0]])
    pts = affordable_points(Scene.from_arrays(depth, K, aff), PlannerConfig())
    rows, cols = np.nonzero((depth > 0) & (aff > PlannerConfig().affordance_threshold))
    want = backproject(
        rows.astype(np.float64), cols.astype(np.float64), depth[rows, cols].astype(np.float64), K
    )
    assert np.array_equal(pts.pixels, np.stack([rows, cols], axis=1))
    assert np.array_equal(pts.points, want)
