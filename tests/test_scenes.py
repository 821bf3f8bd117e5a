import numpy as np
import pytest

from planner import InputFileError
from planner.sim.builtin import BUILTIN_SCENES, builtin_scene
from planner.sim.primitives import Box, render


def test_render_depth_ids_and_normals() -> None:
    s = render([Box((0.0, 0.0, 0.75), (0.1, 0.1, 0.1))], width=160, height=120)
    h, w = s.shape
    assert (h, w) == (120, 160)
    assert s.depth[h // 2, w // 2] == pytest.approx(0.70, abs=1e-4)  # the box top
    assert s.depth[2, 2] == pytest.approx(0.8, abs=1e-4)  # the floor (depth is z, not range)
    ids = s.truth["object_id"]
    assert ids[h // 2, w // 2] == 1 and ids[2, 2] == 0
    assert np.allclose(s.truth["normals"][h // 2, w // 2], [0, 0, -1], atol=1e-5)
    assert s.affordance[h // 2, w // 2] == pytest.approx(1.0)
    assert s.affordance[2, 2] == 0


def test_builtin_scenes() -> None:
    for name in BUILTIN_SCENES:
        s = builtin_scene(name)
        assert s.name == name and s.affordance.max() > 0.5
    with pytest.raises(InputFileError, match="two_boxes"):
        builtin_scene("nope")


def test_ray_cast_plane_back_projects_onto_itself() -> None:
    """Pixel (v, u) is ray-cast through its centre at integer (u, v), the convention of
    backproject; half a pixel off would put a plane tilted 30 deg 0.3 mm off itself."""
    from planner.geometry.camera import backproject
    from planner.sim.primitives import intrinsics
    from planner.sim.raycast import cast

    n = np.array([np.sin(np.radians(30)), 0.2, -np.cos(np.radians(30))])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    o = np.array([0.0, 0.0, 0.8])
    corners = np.array([o + 2 * (s * e1 + t * e2) for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]])  # both sides
    K = intrinsics(160, 120)
    depth, labels, _ = cast([((corners, faces), 1)], K, 160, 120)
    assert (labels == 1).all()
    v, u = np.mgrid[0:120, 0:160].astype(np.float64)
    p = backproject(v, u, depth, K)
    assert np.abs((p - o) @ n).max() < 5e-5
