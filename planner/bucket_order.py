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
