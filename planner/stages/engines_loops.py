"""Compiled inner loops (numba) of the sparse engine (planner/stages/engines.py): the anchored
hit search and its radix sort (the scatter search for six or more cups:
:mod:`planner.stages.scatter_loops`; the normal check's nearest-point search:
:mod:`planner.stages.normal_check_loops`).

Both stages visit every (occupied cell, orientation, cup) and stop early: a candidate is
anchored at its lowest active cup, so a cup below the anchor on an occupied cell ends the
lookups for that anchor, and the normal check of a candidate stops at its first failing cup. In
numpy each early stop becomes another filtered copy of the work arrays, and those copies, not
the lookups, took 85 % of the time (array_4x4 on the real scene: 1.0 s for the engine and as
much for the check). Here each early stop is a ``break``. The answers are the same, element
for element, as the references the tests compare them with: the paper's dense engine and a
brute force for the hits, and the KD-tree check (planner/stages/normal_check.py ``check_normals``,
which also serves points too widely spread to bin) for the normal check.

The loops are compiled on first use and cached on disk (``cache=True``), so a process pays the
compilation (about a second) only the first time on a machine.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner._moved import moved_names


@njit(cache=True, inline="always")
def _occupied(lin: np.int64, table: np.ndarray, keys: np.ndarray) -> bool:
    """Whether a padded linear cell index is occupied: the dense table when it has entries,
    else a binary search in the sorted keys."""
    if table.size:
        return table[lin]
    lo, hi = 0, keys.size
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < lin:
            lo = mid + 1
        else:
            hi = mid
    return lo < keys.size and keys[lo] == lin


BRANCH_FREE_MIN_CUPS = 8
"""Fewest cups for which :func:`anchored_hits` looks every cup of an anchor up at once (with
a dense table). Measured on the real scene and `make run`'s bin, one thread: 16 cups 7-13 %
faster than the early-out loops, 4 cups 16 % slower, 2 cups the same."""


@njit(cache=True, nogil=True)
def anchored_hits(
    lin_o: np.ndarray,
    cells_o: np.ndarray,
    off_lin: np.ndarray,
    offsets: np.ndarray,
    table: np.ndarray,
    keys: np.ndarray,
    min_cups: int,
    max_out: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Every (orientation k, TCP cell) where at least ``min_cups`` cups land on occupied cells,
    by orientation, then TCP cell (lexicographic).

    ``lin_o``: (M,) padded linear index of the occupied cells, ``cells_o`` (M, 3) their
    indices; ``off_lin``: (K, n) linear cup offsets from the TCP, ``offsets`` (K, n, 3) the
    same as cell offsets; ``table``: (cells,) bool occupancy of the padded cells, or empty,
    then ``keys`` (M,) the sorted linear indices of the occupied cells. Returns the
    orientation, the (C, 3) TCP cell and the bitmask of each hit, and whether more than
    ``max_out`` hits were found (then the output stops there).

    Each hit is found once, from its lowest active cup (the anchor) on an occupied cell, so
    the TCP cells of one orientation come in one rising run per anchor cup (``lin_o`` is
    sorted); the runs are merged per orientation here, instead of a stable sort of all hits
    afterwards (45 ms of the 16-cup array's 0.7 s on the real scene).
    """
    m_cells = lin_o.size
    n_orient, n_cups = off_lin.shape
    cap = 1024
    out_k = np.empty(cap, np.int64)
    out_t = np.empty(cap, np.int64)
    out_m = np.empty(cap, np.int64)
    out_i = np.empty(cap, np.int64)
    out_b = np.empty(cap, np.int64)
    n = 0
    over = False
    dense = table.size > 0 and n_cups >= BRANCH_FREE_MIN_CUPS
    for k in range(n_orient):
        if over:
            break
        start = n
        for m in range(m_cells):
            if over:
                break
            for i in range(n_cups - min_cups + 1):
                base = lin_o[m] - off_lin[k, i]
                if dense:
                    # Every cup at once, without a branch per look-up: on a surface's edges
                    # which cups are occupied is a coin toss, and for many cups the
                    # mispredicted branches of the loops below cost more than looking all
                    # of them up (see BRANCH_FREE_MIN_CUPS); the same hits.
                    bits = np.int64(0)
                    for j in range(n_cups):
                        bits |= np.int64(table[base + off_lin[k, j]]) << j
                    if bits & ((np.int64(1) << i) - 1):
                        continue  # a lower cup is occupied: the hit is found from it
                    count = _popcount(bits)
                else:
                    lower_empty = True
                    for j in range(i):
                        if _occupied(base + off_lin[k, j], table, keys):
                            lower_empty = False
                            break
                    if not lower_empty:
                        continue
                    bits = np.int64(1) << i
                    count = 1
                    for j in range(i + 1, n_cups):
                        if count + (n_cups - j) < min_cups:
                            break
                        if _occupied(base + off_lin[k, j], table, keys):
                            bits |= np.int64(1) << j
                            count += 1
                if count < min_cups:
                    continue
                if n == max_out:
                    over = True
                    break
                if n == cap:
                    cap *= 2
                    out_k = _grow(out_k, cap)
                    out_t = _grow(out_t, cap)
                    out_m = _grow(out_m, cap)
                    out_i = _grow(out_i, cap)
                    out_b = _grow(out_b, cap)
                out_k[n] = k
                out_t[n] = base
                out_m[n] = m
                out_i[n] = i
                out_b[n] = bits
                n += 1
        if n - start > 1 and n_cups - min_cups > 0:
            # A TCP has one anchor, so the keys of one orientation are distinct.
            order = radix_order(out_t[start:n]) + start
            out_m[start:n] = out_m[order]
            out_i[start:n] = out_i[order]
            out_b[start:n] = out_b[order]
    return out_k[:n], hit_cells(cells_o, offsets, out_k, out_m, out_i, n), out_b[:n], over


@njit(cache=True)
def hit_cells(
    cells_o: np.ndarray,
    offsets: np.ndarray,
    orientation: np.ndarray,
    cell: np.ndarray,
    cup: np.ndarray,
    n: int,
) -> np.ndarray:
    """(n, 3) TCP cells of the first ``n`` hits, each found from occupied cell ``cell[r]``
    (a row of the (M, 3) ``cells_o``) by cup ``cup[r]``: that cell less the cup's offset in
    orientation ``orientation[r]`` of the (K, n_cups, 3) ``offsets``."""
    out = np.empty((n, 3), np.int64)
    for r in range(n):
        for d in range(3):
            out[r, d] = cells_o[cell[r], d] - offsets[orientation[r], cup[r], d]
    return out


RADIX_BITS = 11
"""Bits of one digit of :func:`radix_order` (2048 buckets: two passes cover the linear cell
indices of a few million padded cells)."""


@njit(cache=True)
def radix_order(keys: np.ndarray) -> np.ndarray:
    """The (n,) int64 order that sorts (n,) int64 ``keys`` (stable), by least-significant
    digit first, :data:`RADIX_BITS` at a time, from their minimum. For the hits of one
    orientation (a thousand or two linear cell indices) it took a quarter of numba's
    argsort's time (the 16-cup array on `make run`'s bin: 33 against 133 ms in all)."""
    n = keys.size
    idx = np.arange(n)
    if n < 2:
        return idx
    lo = keys.min()
    span = keys.max() - lo
    tmp = np.empty(n, np.int64)
    count = np.empty((1 << RADIX_BITS) + 1, np.int64)
    digit = (1 << RADIX_BITS) - 1
    shift = 0
    while True:
        count[:] = 0
        for j in range(n):
            count[((keys[idx[j]] - lo) >> shift & digit) + 1] += 1
        for d in range(1 << RADIX_BITS):
            count[d + 1] += count[d]
        for j in range(n):
            e = idx[j]
            d = (keys[e] - lo) >> shift & digit
            tmp[count[d]] = e
            count[d] += 1
        idx, tmp = tmp, idx
        shift += RADIX_BITS
        if span >> shift == 0:
            return idx


@njit(cache=True, inline="always")
def _popcount(x: np.int64) -> int:
    """Set bits of a non-negative int64 below 2**63 (SWAR: pairs, nibbles, bytes summed)."""
    x = x - ((x >> 1) & 0x5555555555555555)
    x = (x & 0x3333333333333333) + ((x >> 2) & 0x3333333333333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F0F0F0F0F
    return int((x * 0x0101010101010101) >> 56)


@njit(cache=True)
def _grow(a: np.ndarray, cap: int) -> np.ndarray:
    b = np.empty(cap, a.dtype)
    b[: a.size] = a
    return b


# The names this module held before the split, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
