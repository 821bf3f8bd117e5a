"""Seal math: the published lip model's factors (shared by the seal judge, the ground-truth
map and the planner's contact stage) and the analytic affordance's footprint score of the
measured depth: how well a suction cup seals at each pixel.

A cup pressed on the surface seals when the surface under its contact disc is flat (plane-fit
residual of the points in the cup's footprint), the normals under it agree (their spread), the
disc lies on readings (and on one object, when that is known) and, when an approach direction
is given, the lip can deform to follow the surface's tilt against that approach. The tilt term
is the deformation factor of the independent seal judge (:mod:`planner.sim.seal_judge`):
a lip of radius r meeting a plane tilted by theta must deform by r tan(theta), scored
``exp(-(r tan(theta) / LIP_SIGMA_M)^2)``.

The footprint is sized per pixel from that pixel's own depth (``r fx / z``), so that a cup on a
tall object and one on the tote floor both see their true 2r disc.

This is core code: nothing here imports the simulation (:mod:`planner.sim`).
"""

from __future__ import annotations

import numpy as np

from planner.geometry.camera import point_map

LIP_SIGMA_M = 0.00422
"""Lip deformation (metres, along the approach) at which the deformation factor falls to 1/e.
Calibrated so that a 10 mm cup on a plane tilted 10 deg against its approach scores 0.84 and
20 deg 0.48 (see :mod:`planner.sim.seal_judge`)."""

FIT_SIGMA_M = 0.0015
"""RMS residual (metres) of the lip's contact points about their best-fit plane at which the fit
factor falls to 1/e: a 20 mm cup keeps sealing on a 50-60 mm can."""

SEAL_THRESHOLD = 0.5
"""A cup seals when its seal score reaches this (a flat face tilted about 19 deg for r = 10 mm)."""

COMPLIANT_RESIDUAL_MAX = 0.003
COMPLIANT_SPREAD_MAX = 0.06
"""A bellows cup's lip conforms to about 3 mm of relief and a 20 degree cone of normals."""


def deformation_factor(deformation_m: np.ndarray | float) -> np.ndarray:
    """exp(-(d / LIP_SIGMA_M)^2) of the lip's deformation d (metres, any shape)."""
    d = np.asarray(deformation_m, dtype=np.float64)
    return np.exp(-((d / LIP_SIGMA_M) ** 2))


def fit_factor(rms_m: np.ndarray | float) -> np.ndarray:
    """exp(-(rms / FIT_SIGMA_M)^2) of the lip points' plane-fit RMS residual (metres)."""
    e = np.asarray(rms_m, dtype=np.float64)
    return np.exp(-((e / FIT_SIGMA_M) ** 2))


def tilt_factor(cup_radius: float, cos_tilt: np.ndarray | float) -> np.ndarray:
    """Deformation factor of a lip of ``cup_radius`` metres meeting a plane tilted by the angle
    whose cosine is given (any shape): the lip's far side must travel r tan(theta)."""
    c = np.clip(np.abs(np.asarray(cos_tilt, dtype=np.float64)), 1e-6, 1.0)
    return deformation_factor(cup_radius * np.sqrt(1.0 - c * c) / c)


def window_px(cup_radius: float, K: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(H, W) int64 half-width, pixels, of the cup's footprint at each pixel's own depth
    (at least 1, at most the image's longer side; pixels without a reading get the footprint
    at the median depth)."""
    valid = depth > 0
    z_fill = float(np.median(depth[valid])) if valid.any() else 1.0
    z = np.where(valid, depth, z_fill).astype(np.float64)
    # Readings of a few millimetres (or a huge focal length) give footprints of millions of
    # pixels, and the smoothing sized from them asked scipy for gigabytes (issue #33). A
    # window of half-width max(H, W) already holds the whole image from every pixel, so its
    # sums are those of any wider one, and the one term that reads its nominal area, the
    # cover, stays under 25 % (H W / (2 max(H, W) + 1)^2) either way: the cap changes no
    # score. It also keeps the cast to int64 finite.
    with np.errstate(over="ignore", divide="ignore"):
        r = np.minimum(cup_radius * K[0, 0] / z, float(max(depth.shape)))
    return np.maximum(1, np.rint(r)).astype(np.int64)


class BoxWindows:
    """Sums over a (2r+1)^2 window centred on each pixel, r (H, W) int per pixel; outside the
    image counts as zero. Summed-area tables: one pass whatever the window sizes."""

    def __init__(self, r_px: np.ndarray) -> None:
        h, w = r_px.shape
        v, u = np.mgrid[0:h, 0:w]
        v0, v1 = np.clip(v - r_px, 0, h), np.clip(v + r_px + 1, 0, h)
        u0, u1 = np.clip(u - r_px, 0, w), np.clip(u + r_px + 1, 0, w)
        # Flat indices into the (H + 1, W + 1) table of the four corners of every window.
        self._corners = [a * (w + 1) + b for a, b in ((v1, u1), (v0, u1), (v1, u0), (v0, u0))]
        self.shape = (h, w)
        self.area = ((2 * r_px + 1) ** 2).astype(np.float64)

    def sum(self, img: np.ndarray) -> np.ndarray:
        """(H, W) window sums of ``img`` (H, W)."""
        h, w = self.shape
        s = np.zeros((h + 1, w + 1))
        s[1:, 1:] = np.cumsum(np.cumsum(img, axis=0, dtype=np.float64), axis=1)
        f = s.reshape(-1)
        a, b, c, d = self._corners
        return f[a] - f[b] - f[c] + f[d]

    def mean(self, img: np.ndarray) -> np.ndarray:
        """(H, W) window means of ``img`` (H, W)."""
        return self.sum(img) / self.area


def seal_quality(
    depth: np.ndarray,
    K: np.ndarray,
    normals: np.ndarray,
    cup_radius: float,
    residual_max: float = COMPLIANT_RESIDUAL_MAX,
    spread_max: float = COMPLIANT_SPREAD_MAX,
    same_object: np.ndarray | None = None,
    approach: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W) float64 in [0, 1]: plane-fit and normal-spread scores of each pixel's footprint,
    times the share of the footprint on readings (or on the pixel's own object, when given),
    times the lip's tilt factor against ``approach``.

    Args:
        depth: (H, W) metres, 0 = no reading.
        K: (3, 3) intrinsics.
        normals: (H, W, 3) unit normals towards the camera (zero rows: unknown).
        cup_radius: metres; the footprint is sized from each pixel's depth.
        residual_max: metres of RMS plane-fit residual at which the plane score reaches 0.
        spread_max: normal spread (1 - |mean normal|) at which the normal score reaches 0.
        same_object: optional (H, W) share of the footprint on the pixel's own object.
        approach: optional unit approach direction (into the surface), (3,) for every pixel or
            (H, W, 3); None means each pixel is approached along its own footprint's normal
            (no tilt).
    """
    valid = depth > 0
    r_px = window_px(cup_radius, K, depth)
    win = BoxWindows(r_px)
    w = valid.astype(np.float64)
    frac = win.mean(w)
    count = np.maximum(win.sum(w), 1e-12)
    pts = point_map(depth, K)
    # Centre the coordinates so that the summed-area tables keep their precision.
    ref = pts[valid].mean(axis=0) if valid.any() else np.zeros(3)
    p = (pts - ref) * w[..., None]
    mean = np.stack([win.sum(p[..., a]) for a in range(3)], axis=-1) / count[..., None]
    cov = np.empty((*depth.shape, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            m = win.sum(p[..., a] * p[..., b]) / count
            cov[..., a, b] = cov[..., b, a] = m - mean[..., a] * mean[..., b]
    evals, evecs = np.linalg.eigh(cov)
    rms = np.sqrt(np.maximum(evals[..., 0], 0.0))
    has_n = (np.linalg.norm(normals, axis=-1) > 0).astype(np.float64)
    cnt = np.maximum(win.sum(has_n), 1e-12)
    mean_n = np.stack([win.sum(normals[..., a]) for a in range(3)], axis=-1) / cnt[..., None]
    spread = 1.0 - np.linalg.norm(mean_n, axis=-1)
    s_plane = np.clip(1.0 - rms / residual_max, 0.0, 1.0)
    s_normal = np.clip(1.0 - spread / spread_max, 0.0, 1.0)
    cover = frac if same_object is None else same_object
    # A cup over missing readings or over an edge cannot be trusted to seal.
    s_cover = np.clip((cover - 0.9) / 0.1, 0.0, 1.0)
    out = s_plane * s_normal * s_cover
    if approach is not None:
        app = np.broadcast_to(np.asarray(approach, dtype=np.float64), (*depth.shape, 3))
        # The footprint's plane normal: the covariance's least-spread direction.
        out = out * tilt_factor(cup_radius, np.einsum("hwc,hwc->hw", evecs[..., 0], app))
    out[~valid] = 0.0
    return out
