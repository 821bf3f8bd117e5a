"""Cubes over a point set, for the compiled searches (the normal check's nearest point, the
suppression's neighbours): which cubes there are and which cube each point lies in."""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.compute.short_axes import column_bounds

MAX_CUBES = 2**24
"""Most cubes a search bins points into (a start table of 8 bytes a cube); a set spread wider
(a far outlier) is searched with the KD-tree instead."""


def cube_grid(points: np.ndarray, cube: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The origin (3,) float64 and the cubes per axis (3,) int64 of cubes of ``cube`` metres
    from the minimum bound of (N, 3) points; None when there would be more than
    :data:`MAX_CUBES` (or no point is finite)."""
    if len(points):
        lo, hi = column_bounds(points)
        span = np.floor((hi - lo) / cube) + 1
    else:
        lo, span = np.zeros(3), np.ones(3)
    if not np.all(np.isfinite(span)) or float(np.prod(span)) > MAX_CUBES:
        return None
    return lo.astype(np.float64), span.astype(np.int64)


def cube_keys(points: np.ndarray, lo: np.ndarray, dims: np.ndarray, cube: float) -> np.ndarray:
    """(N,) int64 linear index of each point's cube (row-major over ``dims``): per axis the
    floor of (p - lo) / cube, at most dims - 1. A compiled loop with numpy's operations in
    numpy's order (the same keys): numpy took 0.17 ms for the real scene's 17k points,
    column by column, and a broadcast of the whole took twice as long."""
    return _keys(
        np.ascontiguousarray(points, dtype=np.float64),
        np.asarray(lo, dtype=np.float64),
        np.asarray(dims, dtype=np.int64),
        float(cube),
    )


@njit(cache=True)
def _keys(points: np.ndarray, lo: np.ndarray, dims: np.ndarray, cube: float) -> np.ndarray:
    n = points.shape[0]
    out = np.empty(n, np.int64)
    for i in range(n):
        g0 = min(np.int64(np.floor((points[i, 0] - lo[0]) / cube)), dims[0] - 1)
        g1 = min(np.int64(np.floor((points[i, 1] - lo[1]) / cube)), dims[1] - 1)
        g2 = min(np.int64(np.floor((points[i, 2] - lo[2]) / cube)), dims[2] - 1)
        out[i] = (g0 * dims[1] + g1) * dims[2] + g2
    return out
