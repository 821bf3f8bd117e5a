import numpy as np

from planner import PlannerConfig, Scene
from planner.points import affordable_points, image_normals, open3d_normals, point_map, project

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
