"""A stable counting sort of small integer keys: the order ``np.argsort(kind="stable")`` gives,
in O(N + buckets) instead of a merge sort (0.8 of the 1.3 ms the real scene's points took to
bin for the normal check)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def bucket_order(keys: np.ndarray, n_buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """(N,) int64 keys in [0, n_buckets) -> the (N,) stable sorting order and the
    (n_buckets + 1,) int64 start of each bucket's run in it."""
    starts = np.zeros(n_buckets + 1, np.int64)
    for k in keys:
        starts[k + 1] += 1
    for b in range(n_buckets):
        starts[b + 1] += starts[b]
    fill = starts[:-1].copy()
    order = np.empty(keys.size, np.int64)
    for i in range(keys.size):
        order[fill[keys[i]]] = i
        fill[keys[i]] += 1
    return order, starts


@njit(cache=True)
def bucket_counts(keys: np.ndarray, n_buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """(N,) int64 keys in [0, n_buckets) -> the buckets they fill, ascending, and how many
    keys each holds: ``np.unique(keys, return_counts=True)`` by counting. numpy's bincount
    and flatnonzero over the buckets took 0.39 ms for the real scene's voxel grid (150k
    cells, 1.6k occupied), this 0.14."""
    per = np.zeros(n_buckets, np.int64)
    for k in keys:
        if not 0 <= k < n_buckets:
            # A compiled loop does not check its indices: a key outside would write elsewhere.
            raise ValueError("bucket_counts: a key outside [0, n_buckets)")
        per[k] += 1
    m = 0
    for b in range(n_buckets):
        if per[b]:
            m += 1
    buckets = np.empty(m, np.int64)
    counts = np.empty(m, np.int64)
    m = 0
    for b in range(n_buckets):
        if per[b]:
            buckets[m] = b
            counts[m] = per[b]
            m += 1
    return buckets, counts
