"""Compiled hit search by scatter (numba), the sparse engine's search for grippers with many
cups (planner/stages/engines.py).

:func:`planner.stages.engines_loops.anchored_hits` visits every (occupied cell, orientation, anchor
cup) and looks all the cups of that TCP up: n (n - min_cups + 1) look-ups per cell and
orientation, 240 for 16 cups. Here each occupied cell instead tells every TCP it could
serve: cup i lands on cell m from the TCP ``lin_o[m] - off_lin[k, i]``, so a TCP's bits are
gathered in a hash table of the orientation's TCPs, n insertions per cell and orientation.
A TCP becomes a hit when its count of cups reaches ``min_cups``; the hits of an orientation
are then sorted by their linear cell index (distinct: each TCP has one slot). The answers
are the same, element for element and in order, as ``anchored_hits`` (the tests compare
them). Measured on the 16-cup array, one thread: 174 -> 49-72 ms on the real scene, 790 ->
330-380 ms on `make run`'s bin; with fewer cups the look-ups' early outs win back (four_cup
on the real scene: 8.4 against 9.0 ms), hence :data:`SCATTER_MIN_CUPS`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.compute.threads import thread_count
from planner.stages.engines_loops import hit_cells, radix_order

SCATTER_MIN_CUPS = 6
"""Fewest cups for which the sparse engine searches by scatter. Measured on the 16-cup
array's orientations with its first n cups, one thread, look-ups against scatter (ms): real
scene 4 cups 12.7 / 10.0, 6 cups 31 / 17, 8 cups 48 / 20; `make run`'s bin 47 / 38, 108 / 60,
225 / 113; the four-cup preset (whose layouts repeat, so fewer are searched) 8.4 / 9.0."""

SLOTS_PER_INSERT = 4
"""Hash slots per insertion of one orientation (occupied cells x cups), rounded up to a power
of two: with linear probing at most a quarter full, probes stay short (2x made the search
6-20 % slower)."""

SLOT_BYTES = 32
"""One slot: the TCP's linear index, its cups' bits, the cell and cup it was first reached
from, and the orientation that owns it with its count of cups."""


@njit(cache=True)
def table_slots(n_cells: int, n_cups: int) -> int:
    """Slots of the hash table :func:`scatter_hits` allocates for ``n_cells`` occupied cells
    and ``n_cups`` cups: :data:`SLOTS_PER_INSERT` per insertion, rounded up to a power of
    two (at least 16)."""
    need = max(SLOTS_PER_INSERT * n_cells * n_cups, 16)
    size = 16
    while size < need:
        size *= 2
    return size


def scatter_table_bytes(n_cells: int, n_cups: int) -> int:
    """Bytes of the hash table :func:`scatter_hits` allocates for ``n_cells`` occupied cells
    and ``n_cups`` cups (one per thread that runs it)."""
    return int(table_slots(n_cells, n_cups)) * SLOT_BYTES


def scatter_bytes(n_occupied: int, n_cups: int, max_bytes: int) -> int:
    """Bytes of the sparse engine's scatter hash tables (one per thread), or 0 when it looks
    cups up instead: fewer than :data:`SCATTER_MIN_CUPS` cups, or tables that would take
    over a quarter of ``max_bytes``."""
    if n_cups < SCATTER_MIN_CUPS:
        return 0
    need = scatter_table_bytes(n_occupied, n_cups) * thread_count()
    return need if need <= max_bytes // 4 else 0


@njit(cache=True, nogil=True)
def scatter_hits(
    lin_o: np.ndarray,
    cells_o: np.ndarray,
    off_lin: np.ndarray,
    offsets: np.ndarray,
    min_cups: int,
    max_out: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """:func:`planner.stages.engines_loops.anchored_hits` without the occupancy: every (orientation
    k, TCP cell) where at least ``min_cups`` cups land on the (M,) occupied cells ``lin_o``
    (padded linear indices, distinct; ``cells_o`` (M, 3) their indices), by orientation, then
    TCP cell. ``off_lin``: (K, n) linear cup offsets, ``offsets`` (K, n, 3) the same as cell
    offsets. Returns the orientation, the (C, 3) TCP cell and the bitmask of each hit, and
    whether more than ``max_out`` were found (then the output stops there)."""
    m_cells = lin_o.size
    n_orient, n_cups = off_lin.shape
    size = table_slots(m_cells, n_cups)
    wrap = size - 1
    # Columns: key, bits, 64 * cell + cup of the lowest cup so far, 256 * (k + 1) + count.
    # The owner column says whether a slot is this orientation's, so nothing is cleared.
    slot = np.zeros((size, 4), np.int64)
    hits = np.empty(m_cells * n_cups, np.int64)
    # Rows: each hit's orientation, occupied cell, cup (the lowest) and bits.
    out = np.empty((4, 1024), np.int64)
    n = 0
    over = False
    for k in range(n_orient):
        owner = k + 1
        n_hits = 0
        for m in range(m_cells):
            lm = lin_o[m]
            for i in range(n_cups):
                t = lm - off_lin[k, i]
                # Linear probing from the index itself: a cell's TCPs lie near its own, so
                # neighbouring cells probe neighbouring slots (a mixing hash was slower).
                h = t & wrap
                while slot[h, 3] >> 8 == owner and slot[h, 0] != t:
                    h = (h + 1) & wrap
                if slot[h, 3] >> 8 != owner:
                    slot[h, 0] = t
                    slot[h, 1] = np.int64(1) << i
                    slot[h, 2] = m * 64 + i
                    slot[h, 3] = (owner << 8) | 1
                    count = 1
                else:
                    slot[h, 1] |= np.int64(1) << i
                    slot[h, 3] += 1
                    count = slot[h, 3] & 255
                    if i < slot[h, 2] & 63:
                        slot[h, 2] = m * 64 + i
                if count == min_cups:
                    hits[n_hits] = h
                    n_hits += 1
        keys = np.empty(n_hits, np.int64)
        for j in range(n_hits):
            keys[j] = slot[hits[j], 0]
        order = radix_order(keys)
        if n + n_hits > out.shape[1]:
            cap = out.shape[1]
            while cap < n + n_hits:
                cap *= 2
            grown = np.empty((4, cap), np.int64)
            grown[:, :n] = out[:, :n]
            out = grown
        for j in range(n_hits):
            if n == max_out:
                over = True
                break
            h = hits[order[j]]
            out[0, n] = k
            out[1, n] = slot[h, 2] >> 6
            out[2, n] = slot[h, 2] & 63
            out[3, n] = slot[h, 1]
            n += 1
        if over:
            break
    k_of, m_of, i_of, bits_of = out[0], out[1], out[2], out[3]
    return k_of[:n], hit_cells(cells_o, offsets, k_of, m_of, i_of, n), bits_of[:n], over
