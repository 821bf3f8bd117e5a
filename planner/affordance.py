"""Analytic suction affordance: a seal-quality estimate from the depth image alone.

A cup seals where the surface under its lip is flat: the estimate combines the plane-fit
residual of the points within the cup radius (smallest eigenvalue of their covariance) and the
spread of their normals (one minus the length of the mean unit normal), each mapped to [0, 1].
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planner.points import image_normals, point_map


def analytic_affordance(
    depth: np.ndarray,
    K: np.ndarray,
    cup_radius: float = 0.01,
    residual_max: float = 0.002,
    spread_max: float = 0.03,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Seal quality per pixel, (H, W) float32 in [0, 1].

    Args:
        depth: (H, W) metres, 0 = no reading.
        K: (3, 3) intrinsics.
        cup_radius: metres; the window is the cup's footprint at the median depth.
        residual_max: metres of RMS plane-fit residual at which the score reaches 0.
        spread_max: normal spread (1 - |mean normal|) at which the score reaches 0
            (0.03 is about a 14 degree cone).
        mask: optional (H, W) bool; pixels outside it (e.g. the empty bin, found by background
            subtraction) get 0.
    """
    valid = depth > 0
    out = np.zeros(depth.shape, dtype=np.float32)
    if not valid.any():
        return out
    z_med = float(np.median(depth[valid]))
    r_px = max(1, round(cup_radius * K[0, 0] / z_med))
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
    lam = np.linalg.eigvalsh(cov)[..., 0]
    rms = np.sqrt(np.maximum(lam, 0.0))
    n = image_normals(depth, K, sigma_px=1.0)
    has_n = (np.linalg.norm(n, axis=-1) > 0).astype(np.float64)
    cnt = np.maximum(ndimage.uniform_filter(has_n, size, mode="constant"), 1e-12)
    mean_n = (
        np.stack(
            [ndimage.uniform_filter(n[..., a], size, mode="constant") for a in range(3)], axis=-1
        )
        / cnt[..., None]
    )
    spread = 1.0 - np.linalg.norm(mean_n, axis=-1)
    s_plane = np.clip(1.0 - rms / residual_max, 0.0, 1.0)
    s_normal = np.clip(1.0 - spread / spread_max, 0.0, 1.0)
    # A cup over missing readings (edges, holes) cannot be trusted to seal.
    s_cover = np.clip((frac - 0.9) / 0.1, 0.0, 1.0)
    score = s_plane * s_normal * s_cover
    score[~valid] = 0.0
    if mask is not None:
        score[~mask] = 0.0
    out[:] = score
    return out
