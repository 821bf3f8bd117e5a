"""Pinhole camera maths: back-projection, projection and image-space surface normals (camera frame,
metres; no Scene, no config)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planner.compute.short_axes import true_pixels
from planner.compute.threads import map_concat, run_all


def point_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project every pixel: (H, W) metres -> (H, W, 3) float64 metres, camera frame."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return backproject(v, u, depth.astype(np.float64), K)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection: (..., 3) metres -> (..., 2) float pixels (u = col, v = row)."""
    z = np.where(points[..., 2] > 1e-9, points[..., 2], np.nan)
    u = (K[0, 0] * points[..., 0] + K[0, 1] * points[..., 1]) / z + K[0, 2]
    v = K[1, 1] * points[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1)


def backproject(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (row, col) at depth z (metres) -> (..., 3) float64 points, camera frame."""
    y = (rows - K[1, 2]) * z / K[1, 1]
    x = (cols - K[0, 2] - K[0, 1] * (rows - K[1, 2]) / K[1, 1]) * z / K[0, 0]
    return np.stack([x, y, z], axis=-1)


def image_normals(
    depth: np.ndarray, K: np.ndarray, sigma_px: float = 1.5, mask: np.ndarray | None = None
) -> np.ndarray:
    """Normals from smoothed central differences of the depth image.

    Returns (H, W, 3) float64 unit normals pointing towards the camera, computed where
    ``mask`` (default: every pixel with a reading) is true; zero where a pixel or one of its
    four neighbours has no reading. Smoothing uses normalised convolution so that missing
    pixels do not drag the depth towards zero.
    """
    sel = depth > 0 if mask is None else mask
    flat, rows, cols = true_pixels(sel)
    out = np.zeros((*depth.shape, 3))
    out.reshape(-1, 3)[flat] = normals_at(depth, K, rows, cols, sigma_px)
    return out


def normals_at(
    depth: np.ndarray, K: np.ndarray, rows: np.ndarray, cols: np.ndarray, sigma_px: float
) -> np.ndarray:
    """Image-space normals at the given pixels only: (N,) rows, cols -> (N, 3) float64.

    Only the bounding box of the pixels (plus the smoothing support) is filtered, which keeps
    this proportional to the affordable region rather than the whole image.
    """
    if rows.size == 0:
        return np.zeros((0, 3))
    h, w = depth.shape
    margin = int(np.ceil(2.5 * sigma_px)) + 2
    r0, r1 = max(int(rows.min()) - margin, 0), min(int(rows.max()) + margin + 1, h)
    c0, c1 = max(int(cols.min()) - margin, 0), min(int(cols.max()) + margin + 1, w)
    crop = depth[r0:r1, c0:c1].astype(np.float64)
    valid = crop > 0
    den = np.zeros((0, 0))
    if sigma_px > 0:
        filled = np.where(valid, crop, 0.0)
        weight = valid.astype(np.float64)
        # scipy's filters release the GIL: the two run at once on two cores.
        crop, den = run_all(
            lambda: ndimage.gaussian_filter(filled, sigma_px, truncate=2.5),
            lambda: ndimage.gaussian_filter(weight, sigma_px, truncate=2.5),
        )
    from planner.geometry.camera_loops import pixel_normals

    crop = np.ascontiguousarray(crop)
    den = np.ascontiguousarray(den)
    valid = np.ascontiguousarray(valid)
    rows = np.asarray(rows, np.int64)
    cols = np.asarray(cols, np.int64)
    K = np.asarray(K, np.float64)
    # Pixel by pixel: slices of them in threads give the same rows (planner/compute/threads.py).
    return map_concat(
        lambda a, b: pixel_normals(crop, den, valid, rows[a:b], cols[a:b], r0, c0, K),
        rows.size,
        PARALLEL_MIN_PIXELS,
    )


PARALLEL_MIN_PIXELS = 16384
"""Fewest pixels per thread of the compiled normals (about half a millisecond)."""


def open3d_normals(points: np.ndarray, knn: int = 30) -> np.ndarray:
    """Open3D KNN normals of (N, 3) metres, oriented towards the camera at the origin."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=max(3, knn)))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    return np.asarray(pcd.normals, dtype=np.float64)
