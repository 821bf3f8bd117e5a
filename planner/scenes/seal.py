"""The seal model: how well a suction cup of a given radius seals at each pixel.

A cup pressed on the surface seals when its contact disc lies on one object, is flat (plane-fit
residual of the surface points under it) and the normals under it agree (their spread), in the
manner of SuctionNet-1Billion's seal score. Used with true depth and normals for ground truth,
and with measured depth by :func:`planner.affordance.analytic_affordance`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planner.points import point_map


def window_px(cup_radius: float, K: np.ndarray, depth: np.ndarray) -> int:
    """Half-width, pixels, of the cup's footprint at the median depth."""
    valid = depth > 0
    z = float(np.median(depth[valid])) if valid.any() else 1.0
    return max(1, round(cup_radius * K[0, 0] / z))


def seal_quality(
    depth: np.ndarray,
    K: np.ndarray,
    normals: np.ndarray,
    r_px: int,
    residual_max: float = 0.002,
    spread_max: float = 0.03,
    same_object: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W) float in [0, 1]: plane-fit and normal-spread scores of the (2r+1)^2 window,
    times the share of the window on readings (and on the same object, when given)."""
    valid = depth > 0
    size = 2 * r_px + 1
    w = valid.astype(np.float64)
    frac = ndimage.uniform_filter(w, size, mode="constant")
    p = point_map(depth, K) * w[..., None]
    safe = np.maximum(frac, 1e-12)
    mean = (
        np.stack(
            [ndimage.uniform_filter(p[..., a], size, mode="constant") for a in range(3)], axis=-1
        )
        / safe[..., None]
    )
    cov = np.empty((*depth.shape, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            m = ndimage.uniform_filter(p[..., a] * p[..., b], size, mode="constant") / safe
            cov[..., a, b] = cov[..., b, a] = m - mean[..., a] * mean[..., b]
    rms = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[..., 0], 0.0))
    has_n = (np.linalg.norm(normals, axis=-1) > 0).astype(np.float64)
    cnt = np.maximum(ndimage.uniform_filter(has_n, size, mode="constant"), 1e-12)
    mean_n = (
        np.stack(
            [ndimage.uniform_filter(normals[..., a], size, mode="constant") for a in range(3)],
            axis=-1,
        )
        / cnt[..., None]
    )
    spread = 1.0 - np.linalg.norm(mean_n, axis=-1)
    s_plane = np.clip(1.0 - rms / residual_max, 0.0, 1.0)
    s_normal = np.clip(1.0 - spread / spread_max, 0.0, 1.0)
    cover = frac if same_object is None else same_object
    # A cup over missing readings or over an edge cannot be trusted to seal.
    s_cover = np.clip((cover - 0.9) / 0.1, 0.0, 1.0)
    out = s_plane * s_normal * s_cover
    out[~valid] = 0.0
    return out


def same_object_fraction(object_id: np.ndarray, r_px: int) -> np.ndarray:
    """Share of each pixel's window that shows the pixel's own object."""
    size = 2 * r_px + 1
    out = np.zeros(object_id.shape)
    for k in np.unique(object_id):
        m = object_id == k
        out[m] = ndimage.uniform_filter(m.astype(np.float64), size, mode="constant")[m]
    return out


COMPLIANT_RESIDUAL_MAX = 0.003
COMPLIANT_SPREAD_MAX = 0.06
"""A bellows cup's lip conforms to about 3 mm of relief and a 20 degree cone of normals."""


def truth_affordance(
    depth: np.ndarray, K: np.ndarray, normals: np.ndarray, object_id: np.ndarray, cup_radius: float
) -> np.ndarray:
    """Ground-truth seal affordance on the true (noise-free) surface, objects only (the bin
    scores 0), for a compliant bellows cup."""
    r = window_px(cup_radius, K, depth)
    q = seal_quality(
        depth,
        K,
        normals,
        r,
        COMPLIANT_RESIDUAL_MAX,
        COMPLIANT_SPREAD_MAX,
        same_object=same_object_fraction(object_id, r),
    )
    q[object_id <= 0] = 0.0
    return q.astype(np.float32)
