"""Per-column bounds of a tall (N, d) array, for the grids the planner builds on its points.

numpy reduces a C-ordered (N, 3) array along axis 0 three values at a time: 0.6 ms for the
real scene's 17k points, where three reductions of the strided columns take 0.03 ms. The
planner took such bounds seven times a plan (4 ms of the real scene's 40 with two cups).
"""

from __future__ import annotations

import numpy as np


def column_bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, d) array with N >= 1 -> its (d,) column minima and maxima, in ``a``'s dtype (NaN
    propagates as in ``a.min(axis=0)``)."""
    lo = np.array([a[:, j].min() for j in range(a.shape[1])], dtype=a.dtype)
    hi = np.array([a[:, j].max() for j in range(a.shape[1])], dtype=a.dtype)
    return lo, hi
