"""Cubes over a point set, for the compiled searches (the normal check's nearest point, the
suppression's neighbours): which cubes there are and which cube each point lies in."""

from __future__ import annotations

import numpy as np

from planner.short_axes import column_bounds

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
    """(N,) int64 linear index of each point's cube (row-major over ``dims``). Column by
    column: numpy broadcasts (N, 3) against (3,) a few values at a time (planner/short_axes.py),
    and this took twice as long as a whole."""
    g = [
        np.minimum(np.floor((points[:, j] - lo[j]) / cube).astype(np.int64), dims[j] - 1)
        for j in range(3)
    ]
    return (g[0] * dims[1] + g[1]) * dims[2] + g[2]
