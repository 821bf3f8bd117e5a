"""Analytic suction affordance: a seal-quality estimate from the depth image alone.

A cup seals where the surface under its lip is flat: the estimate combines the plane-fit
residual of the points within the cup radius (smallest eigenvalue of their covariance) and the
spread of their normals (one minus the length of the mean unit normal), each mapped to [0, 1].
"""

from __future__ import annotations

import numpy as np

from planner.points import image_normals
from planner.scenes.seal import seal_quality, window_px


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
    score = seal_quality(
        depth,
        K,
        image_normals(depth, K, sigma_px=1.0),
        window_px(cup_radius, K, depth),
        residual_max,
        spread_max,
    )
    if mask is not None:
        score[~mask] = 0.0
    out[:] = score
    return out
