"""Analytic suction affordance: a seal-quality estimate from the depth image alone.

A cup seals where the surface under its lip is flat: the estimate combines the plane-fit
residual of the points within the cup radius (smallest eigenvalue of their covariance) and the
spread of their normals (one minus the length of the mean unit normal), each mapped to [0, 1]
(:func:`planner.geometry.seal.seal_quality`). The ground-truth map of generated bins asks the
seal judge's lip model of the true depth instead (:mod:`planner.sim.lip_seal`); the noisy
measured depth cannot resolve a lip's millimetres, so the estimate scores the footprint.
"""

from __future__ import annotations

import numpy as np

from planner.geometry.camera import image_normals
from planner.geometry.seal import (
    COMPLIANT_RESIDUAL_MAX,
    COMPLIANT_SPREAD_MAX,
    seal_quality,
    window_px,
)


def analytic_affordance(
    depth: np.ndarray,
    K: np.ndarray,
    cup_radius: float = 0.01,
    residual_max: float = COMPLIANT_RESIDUAL_MAX,
    spread_max: float = COMPLIANT_SPREAD_MAX,
    mask: np.ndarray | None = None,
    approach: np.ndarray | None = None,
) -> np.ndarray:
    """Seal quality per pixel, (H, W) float32 in [0, 1].

    Args:
        depth: (H, W) metres, 0 = no reading.
        K: (3, 3) intrinsics.
        cup_radius: metres; the window is the cup's footprint at each pixel's own depth.
        residual_max: metres of RMS plane-fit residual at which the score reaches 0.
        spread_max: normal spread (1 - |mean normal|) at which the score reaches 0
            (0.06 is about a 20 degree cone). Both default to the compliant cup of the
            ground-truth seal model, so that the estimate and the truth use one model.
        mask: optional (H, W) bool; pixels outside it (e.g. the empty bin, found by background
            subtraction) get 0.
        approach: optional (3,) unit approach direction, camera frame (e.g. (0, 0, 1) for
            picks straight down the optical axis); the lip's tilt against it lowers the score.
            None: every pixel is approached along its own surface normal.
    """
    valid = depth > 0
    out = np.zeros(depth.shape, dtype=np.float32)
    if not valid.any():
        return out
    r_med = float(np.median(window_px(cup_radius, K, depth)[valid]))
    # Normals smoothed at a third of the cup's footprint: sensor noise at the pixel scale is
    # not what the cup's lip feels.
    score = seal_quality(
        depth,
        K,
        image_normals(depth, K, sigma_px=max(1.0, r_med / 3)),
        cup_radius,
        residual_max,
        spread_max,
        approach=approach,
    )
    if mask is not None:
        score[~mask] = 0.0
    out[:] = score
    return out
