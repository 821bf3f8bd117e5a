"""The support a bin's objects rest on (the tote floor), found in the depth image alone.

A depth-only affordance estimate does not know what is an object: the tote floor is the
flattest surface in view, so it scores highest, and a single-cup planner given that map picks
the floor (30-38 % of the analytic map above 0.5 lay on it on generated bins). A real cell
rarely has a clean background image at hand; it does know which way is down.

:func:`support_mask` finds the support plane with Open3D's RANSAC plane fit
(``segment_plane``) on the lowest 5 %, then the lowest quarter, of the points along "down"
(the world's -z seen from the camera). A plane is accepted only when

* its normal is within ``MAX_TILT_DEG`` of down (a floor, not a wall or a leaning face),
* it holds at least ``MIN_SHARE`` of the points with a reading, and
* almost nothing lies below it (``MAX_BELOW_SHARE`` of the points more than three tolerances
  under it): the support is the bottom of the scene, not a low box top with floor around it.

Pixels within the tolerance above that plane (or below it) are the support. The rule needs
the camera's pose (world z up); without one nothing is masked. (Taking the optical axis for
down went wrong on the real Suction FCN scene, whose camera looks in at about 35 degrees: the
plane it took held more objects than floor.) When no plane passes, nothing is masked either,
so a full bin whose floor is hidden keeps its whole map. A box lying flat at the very bottom
of an otherwise empty view would be taken for the floor and its top masked.
"""

from __future__ import annotations

import math

import numpy as np

from planner.geometry.camera import point_map

MAX_TILT_DEG = 25.0
"""Largest angle between the support plane's normal and down."""
MIN_SHARE = 0.01
"""Least share of the points with a reading on the support plane."""
MAX_BELOW_SHARE = 0.02
"""Largest share of the points more than three tolerances below the support plane."""
MIN_TOLERANCE_M = 0.004
"""Least height above the plane that still counts as support: thinner than a flat pack (8 mm)
and above the sensor noise of a tote floor at 0.8 m (about 2 mm)."""
LOW_PERCENTILES = (5.0, 25.0)
"""The plane is searched among the lowest points, these percentiles of height in turn."""
SAMPLE_POINTS = 40_000
"""Points the plane search sees at most (a seeded sample of the low points)."""


def _down(T_world_camera: np.ndarray) -> np.ndarray:
    """(3,) unit "down" in the camera frame: world -z."""
    d = np.asarray(T_world_camera, dtype=np.float64)[:3, :3].T @ np.array([0.0, 0.0, -1.0])
    return d / np.linalg.norm(d)


def support_mask(
    depth: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray | None = None,
    seed: int = 0,
) -> np.ndarray:
    """(H, W) bool: pixels on the support plane (the tote floor), False everywhere when none
    is found (see the module docstring).

    Args:
        depth: (H, W) metres, 0 = no reading.
        K: (3, 3) intrinsics.
        T_world_camera: (4, 4) camera-to-world transform, world z up; None: no mask.
        seed: seeds the RANSAC sample, so that a frame always gets the same mask.
    """
    import open3d as o3d

    valid = depth > 0
    out = np.zeros(depth.shape, dtype=bool)
    n_valid = int(valid.sum())
    if T_world_camera is None or n_valid < 100:
        return out
    pts = point_map(depth, K)[valid]
    down = _down(T_world_camera)
    height = -pts @ down  # larger is higher
    z = float(np.median(depth[valid]))
    # Noise grows with distance: three times the spread of a structured-light sensor at the
    # scene's depth (0.6 mm + 1.2 mm at 0.7 m, quadratic).
    tol = max(MIN_TOLERANCE_M, 3 * (0.0006 + 0.0012 * (z / 0.7) ** 2))
    o3d.utility.random.seed(seed)
    rng = np.random.default_rng(seed)
    # The lowest 5 % first (a heap of fruit shows little floor, and its sides would outvote it
    # in a larger sample), then the lowest quarter (a floor seen at a slant).
    for q in LOW_PERCENTILES:
        low = np.flatnonzero(height <= np.percentile(height, q))
        if low.size > SAMPLE_POINTS:
            low = rng.choice(low, SAMPLE_POINTS, replace=False)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[low]))
        for _ in range(3):
            if len(cloud.points) < 50:
                break
            (a, b, c, d), inliers = cloud.segment_plane(tol / 2, 3, 200)
            n = np.array([a, b, c])
            norm = float(np.linalg.norm(n))
            if norm < 1e-9:
                break
            n, d = n / norm, d / norm
            if n @ down > 0:  # make the normal point up
                n, d = -n, -d
            above = pts @ n + d  # signed height above the plane
            upright = -(n @ down) >= math.cos(math.radians(MAX_TILT_DEG))
            share = np.count_nonzero(np.abs(above) <= tol) / n_valid
            below = np.count_nonzero(above < -3 * tol) / n_valid
            if upright and share >= MIN_SHARE and below <= MAX_BELOW_SHARE:
                out[valid] = _refined(pts, n, d, down, tol) <= tol
                return out
            cloud = cloud.select_by_index(inliers, invert=True)
    return out


def _refined(pts: np.ndarray, n: np.ndarray, d: float, down: np.ndarray, tol: float) -> np.ndarray:
    """Signed heights (N,) of ``pts`` above the plane n . p + d = 0 once refitted by least
    squares (twice) to all the points within ``tol`` of it. Open3D's RANSAC runs its trials in
    parallel, so the seed alone does not fix the plane it returns (a few pixels at the mask's
    border changed between calls); the refit lands both answers on the same plane, so that a
    frame always gets the same mask."""
    above = pts @ n + d
    for _ in range(2):
        near = pts[np.abs(above) <= tol]
        if len(near) < 3:
            break
        c = near.mean(axis=0)
        # The plane's normal: the direction of least spread of the near points.
        _, vecs = np.linalg.eigh(np.cov((near - c).T))
        n = vecs[:, 0]
        if n @ down > 0:
            n = -n
        above = (pts - c) @ n
    return np.asarray(above)


__all__ = ["support_mask"]
