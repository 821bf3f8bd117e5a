"""Reductions over the short axis of tall (N, 3) arrays, written out column by column; the
rows of such arrays taken by np.take and np.compress; an image's true cells from flat indices.

numpy reduces a C-ordered (N, 3) array along either axis a few values at a time: bounds along
axis 0 took 0.6 ms for the real scene's 17k points, where three reductions of the strided
columns take 0.03 ms, and lengths along axis 1 0.4 ms. The planner took such bounds, lengths
and sums a dozen times a plan (5 ms of the real scene's 40 with two cups). The results are
numpy's, bit for bit (the same operations in the same order).
"""

from __future__ import annotations

import numpy as np


def column_bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, d) array with N >= 1 -> its (d,) column minima and maxima, in ``a``'s dtype (NaN
    propagates as in ``a.min(axis=0)``)."""
    lo = np.array([a[:, j].min() for j in range(a.shape[1])], dtype=a.dtype)
    hi = np.array([a[:, j].max() for j in range(a.shape[1])], dtype=a.dtype)
    return lo, hi


def lengths(v: np.ndarray) -> np.ndarray:
    """Lengths of (..., 3) vectors, as ``np.linalg.norm(v, axis=-1)`` sums them."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def take_rows(a: np.ndarray, index: np.ndarray | slice) -> np.ndarray:
    """``a[index]`` for a tall (N, ...) array and an (N,) bool mask, an (M,) integer index or
    a slice, by ``np.compress`` or ``np.take``: indexing copies each row's few values one at a
    time, and took 0.75 ms to keep half of 56k (N, 3) rows where ``np.compress`` takes 0.13
    (a gather by 56k indices: 0.87 against 0.24 ms). The same rows, in the same order."""
    if isinstance(index, slice):
        return a[index]
    index = np.asarray(index)
    if index.dtype == np.bool_:
        if index.shape != a.shape[:1]:
            raise IndexError(f"a mask of shape {index.shape} for {a.shape[0]} rows")
        return np.compress(index, a, axis=0)
    return np.take(a, index, axis=0)


def true_pixels(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The true cells of an (H, W) array in row-major order: their (N,) int64 flat indices,
    and the rows and columns ``np.nonzero`` gives, from those flat indices (0.13 ms for a
    480 x 640 mask, where np.nonzero takes 0.77: it builds both index arrays a cell at a
    time). The flat indices read and write such images by ``np.take`` and ``ravel()``, a
    quarter of the time of indexing with the rows and columns."""
    if mask.ndim != 2:
        raise ValueError(f"true_pixels: found shape {mask.shape}, expected (H, W)")
    flat = np.flatnonzero(mask)
    rows, cols = np.divmod(flat, max(mask.shape[1], 1))
    return flat, rows, cols
