"""The seal judge's model as a map: the SuctionNet-1Billion lip score of a cup at every pixel
of a true depth image, approached along the true normal (or a given direction).

The independent judge (:mod:`planner.sim.seal_judge`) casts rays onto the true meshes for
each cup a planner proposes; that is too slow for every pixel of an image (about 750 rays per
cup). This map asks the same questions of the noise-free depth image the ray caster made:

* the lip: ``RING_SAMPLES`` points on the cup's rim, in the plane square to the approach
  through the contact point, are projected into the image and lifted onto the true surface
  there (bilinear on the true depth when the four pixels show the same object). Their heights
  above the contact plane, along the approach, are the lip's deformation (the largest) and,
  about their least-squares plane, its fit (RMS);
* score = exp(-(deformation / LIP_SIGMA_M)^2) x exp(-(fit / FIT_SIGMA_M)^2), the judge's;
* 0 when a rim point shows another object, the tote or no reading ("two objects", "lip on the
  tote", "lip over an edge"), when one drops more than ``VOID_DEPTH_M`` below the contact plane
  (a void), or when a surface inside the cup stands more than ``INSIDE_MAX_M`` above the
  lip's plane.

It differs from the judge in what the image cannot see (surfaces hidden from the camera) and
leaves out the cup's cylinder, whose clearance depends on the approach a planner picks (the
planner checks it; the judge checks it again).

This map is the ground-truth affordance of generated scenes (``--affordance truth``,
``scene.truth["affordance"]``): what the planner may be given, not what judges a grasp. The
map and the judge share one model, so that the map calls sealing what the judge calls sealing.
(Until December 2026 the map scored the footprint's flatness and normal spread,
:func:`planner.geometry.seal.seal_quality`: stricter than the judge on curved surfaces, so that
it refused 43 % of the fruit pixels where a cup seals.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner._moved import moved_names
from planner.geometry.seal import FIT_SIGMA_M, LIP_SIGMA_M

RING_SAMPLES = 36
"""Points on the rim (the judge uses 72 bins; half as many change a score by < 0.01)."""
INNER_SAMPLES = 12
"""Points on the ring at half the radius, for the surface inside the cup."""
VOID_DEPTH_M = 0.010
"""A rim point this far below the contact plane is over a void (the judge's void depth)."""
LIFT_PASSES = 3
"""Look-ups per rim point (each slides the query along the approach to the last height)."""
INSIDE_MAX_M = 0.005
"""A surface this far above the lip's plane, inside the cup, spoils the seal (the judge's)."""


@njit(cache=True, inline="always")
def _lift(
    depth: np.ndarray, obj: np.ndarray, label: int, uu: float, vv: float
) -> tuple[bool, float]:
    """The true depth at float pixel (uu, vv) (pixel u's centre at u) on object ``label``:
    bilinear when the four neighbours show it, else the nearest pixel; (False, 0) when the
    nearest pixel is outside the image, has no reading or shows something else."""
    h, w = depth.shape
    ui, vi = math.floor(uu + 0.5), math.floor(vv + 0.5)
    if ui < 0 or vi < 0 or ui >= w or vi >= h or obj[vi, ui] != label or depth[vi, ui] <= 0:
        return False, 0.0
    u0, v0 = math.floor(uu), math.floor(vv)
    if u0 < 0 or v0 < 0 or u0 + 1 >= w or v0 + 1 >= h:
        return True, depth[vi, ui]
    for dv in range(2):
        for du in range(2):
            if obj[v0 + dv, u0 + du] != label or depth[v0 + dv, u0 + du] <= 0:
                return True, depth[vi, ui]
    fu, fv = uu - u0, vv - v0
    top = depth[v0, u0] * (1 - fu) + depth[v0, u0 + 1] * fu
    bottom = depth[v0 + 1, u0] * (1 - fu) + depth[v0 + 1, u0 + 1] * fu
    return True, top * (1 - fv) + bottom * fv


@njit(cache=True)
def _lip_map(
    depth: np.ndarray,
    obj: np.ndarray,
    normals: np.ndarray,
    K: np.ndarray,
    radius: float,
    approach: np.ndarray,
    fixed: bool,
    out: np.ndarray,
) -> None:
    h, w = depth.shape
    fx, sk, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    n_all = RING_SAMPLES + INNER_SAMPLES
    cs = np.empty(n_all)
    sn = np.empty(n_all)
    rad = np.empty(n_all)
    for k in range(n_all):
        ring = k < RING_SAMPLES
        m = RING_SAMPLES if ring else INNER_SAMPLES
        j = k if ring else k - RING_SAMPLES
        phi = (j + 0.5) * 2.0 * math.pi / m
        cs[k], sn[k] = math.cos(phi), math.sin(phi)
        rad[k] = radius if ring else 0.5 * radius
    hs = np.empty(n_all)
    xs = np.empty(n_all)
    ys = np.empty(n_all)
    for v in range(h):
        for u in range(w):
            label = obj[v, u]
            z = depth[v, u]
            if label <= 0 or z <= 0:
                continue
            py = (v - cy) * z / fy
            px = (u - cx - sk * (v - cy) / fy) * z / fx
            pz = z
            if fixed:
                ax, ay, az = approach[0], approach[1], approach[2]
            else:
                ax, ay, az = -normals[v, u, 0], -normals[v, u, 1], -normals[v, u, 2]
            na = math.sqrt(ax * ax + ay * ay + az * az)
            if na < 1e-9:
                continue
            ax, ay, az = ax / na, ay / na, az / na
            # e1 = a x helper, e2 = a x e1: the contact plane's axes.
            if abs(ax) < 0.9:
                hx, hy, hz = 1.0, 0.0, 0.0
            else:
                hx, hy, hz = 0.0, 1.0, 0.0
            e1x, e1y, e1z = ay * hz - az * hy, az * hx - ax * hz, ax * hy - ay * hx
            n1 = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            e1x, e1y, e1z = e1x / n1, e1y / n1, e1z / n1
            e2x, e2y, e2z = ay * e1z - az * e1y, az * e1x - ax * e1z, ax * e1y - ay * e1x
            ok = True
            for k in range(n_all):
                c, s = cs[k] * rad[k], sn[k] * rad[k]
                tx = px + c * e1x + s * e2x
                ty = py + c * e1y + s * e2y
                tz = pz + c * e1z + s * e2z
                # The judge measures along the approach; the image along the line of sight.
                # Slide the query along the approach to the height found and look again
                # (LIFT_PASSES times), so that the height is read at the rim's own place.
                hk = dx = dy = dz = 0.0
                found = True
                for _ in range(LIFT_PASSES):
                    qx, qy, qz = tx - hk * ax, ty - hk * ay, tz - hk * az
                    if qz <= 1e-6:
                        found = False
                        break
                    vv = fy * qy / qz + cy
                    uu = (fx * qx + sk * qy) / qz + cx
                    found, zq = _lift(depth, obj, label, uu, vv)
                    if not found:
                        break
                    ry = (vv - cy) * zq / fy
                    rx = (uu - cx - sk * (vv - cy) / fy) * zq / fx
                    dx, dy, dz = rx - px, ry - py, zq - pz
                    hk = -(dx * ax + dy * ay + dz * az)
                if not found:
                    if k < RING_SAMPLES:
                        ok = False
                        break
                    hs[k] = -1e9  # inside the cup, something else below: not a spoiler
                    xs[k], ys[k] = c, s
                    continue
                hs[k] = hk
                xs[k] = dx * e1x + dy * e1y + dz * e1z
                ys[k] = dx * e2x + dy * e2y + dz * e2z
                if k < RING_SAMPLES and hs[k] < -VOID_DEPTH_M:
                    ok = False
                    break
            if not ok:
                continue
            # Least-squares plane h = c0 x + c1 y + c2 through the rim's points.
            sxx = sxy = syy = sx = sy = sh = sxh = syh = 0.0
            deform = 0.0
            for k in range(RING_SAMPLES):
                x, y, hk = xs[k], ys[k], hs[k]
                sxx += x * x
                sxy += x * y
                syy += y * y
                sx += x
                sy += y
                sh += hk
                sxh += x * hk
                syh += y * hk
                deform = max(deform, abs(hk))
            n = float(RING_SAMPLES)
            mat = np.array([[sxx, sxy, sx], [sxy, syy, sy], [sx, sy, n]])
            rhs = np.array([sxh, syh, sh])
            coef = np.linalg.solve(mat, rhs)
            sq = 0.0
            for k in range(RING_SAMPLES):
                e = coef[0] * xs[k] + coef[1] * ys[k] + coef[2] - hs[k]
                sq += e * e
            inside_ok = True
            for k in range(RING_SAMPLES, n_all):
                if hs[k] - (coef[0] * xs[k] + coef[1] * ys[k] + coef[2]) > INSIDE_MAX_M:
                    inside_ok = False
            if not inside_ok:
                continue
            fit = math.sqrt(sq / n)
            out[v, u] = math.exp(-((deform / LIP_SIGMA_M) ** 2)) * math.exp(
                -((fit / FIT_SIGMA_M) ** 2)
            )


def lip_seal_map(
    depth: np.ndarray,
    K: np.ndarray,
    normals: np.ndarray,
    object_id: np.ndarray,
    cup_radius: float,
    approach: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W) float32 in [0, 1]: the judge's lip score of a cup of ``cup_radius`` metres at each
    pixel of the true depth (H, W) metres with true normals (H, W, 3) towards the camera and
    labels ``object_id`` (H, W) (<= 0: tote or nothing, scored 0). ``approach``: optional (3,)
    unit direction into the surface, camera frame; None approaches each pixel along its normal.
    """
    d = np.ascontiguousarray(depth, dtype=np.float64)
    obj = np.ascontiguousarray(object_id, dtype=np.int64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    fixed = approach is not None
    app = np.asarray(approach if fixed else (0.0, 0.0, 1.0), dtype=np.float64).reshape(3)
    out = np.zeros(d.shape, dtype=np.float64)
    _lip_map(d, obj, nrm, np.asarray(K, dtype=np.float64), float(cup_radius), app, fixed, out)
    return out.astype(np.float32)


__all__ = ["lip_seal_map"]


# truth_affordance, this map's name in planner.scenes.seal, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
