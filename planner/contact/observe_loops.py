"""Compiled depth-image look-ups (numba) of the contact stage: where a point projects, whether that
pixel has a reading and the point it back-projects to (:func:`planner.contact.surface.observe`)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def look_up(
    q0: float, q1: float, q2: float, depth: np.ndarray, K: np.ndarray
) -> tuple[bool, float, float, float, int, int]:
    """One point (camera frame, metres) looked up in the depth image: whether the pixel it
    projects to (rounded, pixel u's centre at u) has a reading, the back-projected point of
    that pixel and its row and column."""
    h, w = depth.shape
    if not q2 > 1e-6:
        return False, 0.0, 0.0, 0.0, 0, 0
    iz = 1.0 / q2
    col = np.floor((K[0, 0] * q0 + K[0, 1] * q1) * iz + (K[0, 2] + 0.5))
    row = np.floor(K[1, 1] * q1 * iz + (K[1, 2] + 0.5))
    if not (col >= 0 and col < w and row >= 0 and row < h):
        return False, 0.0, 0.0, 0.0, 0, 0
    d = np.float64(depth[int(row), int(col)])
    if not d > 0:
        return False, 0.0, 0.0, 0.0, 0, 0
    rr = row - K[1, 2]
    p1 = rr * d / K[1, 1]
    p0 = (col - K[0, 2] - K[0, 1] * rr / K[1, 1]) * d / K[0, 0]
    return True, p0, p1, d, int(row), int(col)


@njit(cache=True)
def observe_points(
    q: np.ndarray, depth: np.ndarray, labels: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """planner/contact/surface.py ``observe`` for (M, 3) points: the back-projected point of
    the pixel each projects to (NaN off the image or without a reading) and that pixel's
    label (0 there), with the same arithmetic, in one pass instead of twenty array temporaries."""
    m = q.shape[0]
    out = np.empty((m, 3))
    lab = np.zeros(m, np.int64)
    for i in range(m):
        found, p0, p1, p2, row, col = look_up(q[i, 0], q[i, 1], q[i, 2], depth, K)
        if not found:
            out[i, :] = np.nan
            continue
        out[i, 0], out[i, 1], out[i, 2] = p0, p1, p2
        lab[i] = labels[row, col]
    return out, lab
