"""Compiled loops (numba) of the camera maths: pixels back-projected (stage 1's affordable
pixels, planner/stages/points.py), and each one's normal from its four neighbours in the
smoothed depth (planner/geometry/camera.py ``normals_at``)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _smoothed(crop: np.ndarray, den: np.ndarray, r: int, c: int) -> float:
    """The depth at (r, c) of a crop, divided by its weight as ``num / np.maximum(den,
    1e-12)`` when ``den`` is given."""
    if den.shape[0] == 0:
        return crop[r, c]
    return crop[r, c] / max(den[r, c], 1e-12)


@njit(cache=True, nogil=True)
def pixel_normals(
    crop: np.ndarray,
    den: np.ndarray,
    valid: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    r0: int,
    c0: int,
    K: np.ndarray,
) -> np.ndarray:
    """planner/geometry/camera.py ``normals_at`` after its smoothing: (N,) pixels (full-image row,
    col) of the (ch, cw) depth ``crop`` cut at (r0, c0) -> (N, 3) unit normals towards the camera,
    zero where a pixel or one of its four neighbours has no reading; the same arithmetic
    (central differences of back-projected neighbours, their cross product) per pixel instead
    of thirty (N, 3) temporaries. ``den``: (ch, cw), the normalised convolution's smoothed
    weights, by which the pixels read are divided (``crop`` then holds the smoothed depths
    times the weights), or (0, 0) for a crop used as it is. Dividing only the five pixels
    each normal reads, not the whole crop first, saved 0.4 of the real scene's 3.5 ms."""
    n = rows.size
    ch, cw = crop.shape
    out = np.zeros((n, 3))
    fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    for k in range(n):
        rr, cc = rows[k] - r0, cols[k] - c0
        if not (0 < cc < cw - 1 and 0 < rr < ch - 1):
            continue
        if not (
            valid[rr, cc]
            and valid[rr, cc - 1]
            and valid[rr, cc + 1]
            and valid[rr - 1, cc]
            and valid[rr + 1, cc]
        ):
            continue
        r, c = float(rows[k]), float(cols[k])
        zr, zl, zd, zu, z = (
            _smoothed(crop, den, rr, cc + 1),
            _smoothed(crop, den, rr, cc - 1),
            _smoothed(crop, den, rr + 1, cc),
            _smoothed(crop, den, rr - 1, cc),
            _smoothed(crop, den, rr, cc),
        )
        # backproject(row, col, z): y = (row - cy) z / fy, x = (col - cx - s (row - cy) / fy) z / fx
        ux = (c + 1 - cx - s * (r - cy) / fy) * zr / fx - (c - 1 - cx - s * (r - cy) / fy) * zl / fx
        uy = (r - cy) * zr / fy - (r - cy) * zl / fy
        uz = zr - zl
        vx = (c - cx - s * (r + 1 - cy) / fy) * zd / fx - (c - cx - s * (r - 1 - cy) / fy) * zu / fx
        vy = (r + 1 - cy) * zd / fy - (r - 1 - cy) * zu / fy
        vz = zd - zu
        n0 = uy * vz - uz * vy
        n1 = uz * vx - ux * vz
        n2 = ux * vy - uy * vx
        norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if not norm > 0:
            continue
        n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
        px = (c - cx - s * (r - cy) / fy) * z / fx
        py = (r - cy) * z / fy
        if n0 * px + n1 * py + n2 * z > 0:
            n0, n1, n2 = -n0, -n1, -n2
        out[k, 0], out[k, 1], out[k, 2] = n0, n1, n2
    return out


@njit(cache=True)
def pixel_points(
    flat: np.ndarray, depth: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The pixels at (N,) int64 flat indices of the (H, W) ``depth`` image back-projected:
    (N, 3) float64 metres (``backproject``'s arithmetic in its order: the same points) and
    their (N, 2) int64 rows and columns. numpy's temporaries, the stack and the casts took
    0.5 ms of a bin's 47k pixels."""
    w = depth.shape[1]
    fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    pts = np.empty((flat.size, 3))
    pix = np.empty((flat.size, 2), np.int64)
    d = depth.ravel()
    for j in range(flat.size):
        r, c = flat[j] // w, flat[j] % w
        pix[j, 0], pix[j, 1] = r, c
        z = np.float64(d[flat[j]])
        rr, cc = np.float64(r), np.float64(c)
        pts[j, 0] = (cc - cx - s * (rr - cy) / fy) * z / fx
        pts[j, 1] = (rr - cy) * z / fy
        pts[j, 2] = z
    return pts, pix
