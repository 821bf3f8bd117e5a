"""Stage 5-6: convolution of the voxel grid with the gripper kernels, and decoding.

Both engines return the same :class:`Candidates`: every (orientation, TCP cell) where at least
``min_cups`` cups land on occupied cells, with a bitmask of those cups.

* ``dense`` is the paper's method: torch ``conv3d`` of the grid with decimal-coded kernels
  (cup j of a group worth 10^-(j+1)), decoded digit by digit (Algorithm 4).
* ``sparse`` uses that every kernel has only n non-zero taps: for an occupied cell o and cup i
  the TCP cell o - offset_i gets bit i. It anchors each candidate at its lowest active cup and
  looks the other cups up in a padded occupancy array, so each candidate is produced once
  and nothing is sorted or scanned densely. Its loop is compiled (planner/stages/engines_loops.py):
  each early stop (a lower cup occupied, too few cups left) is a break, not a filtered copy.

A little over 400 lines on purpose: both engines stay in one module with the candidate format
and the memory estimates they share, which their equivalence tests compare side by side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.compute.short_axes import column_bounds, take_rows
from planner.compute.threads import map_slices, split
from planner.errors import ResourceLimitError
from planner.stages.kernels import decimal_kernels
from planner.stages.voxel_grid import VoxelGrid

DECIMAL_GROUP = 6
"""Cups per decimal-coded conv3d channel: float32 keeps six decimal digits exact."""


@dataclass(frozen=True)
class Candidates:
    """Multiple-cup candidates, sorted by orientation then TCP cell.

    Attributes:
        orientation: (C,) int64 index into the sampled orientations.
        cell: (C, 3) int64 TCP cell index in the unpadded grid (may lie up to h outside it).
        mask: (C,) int64 bitmask of the cups that land on occupied cells (bit i = cup i).
    """

    orientation: np.ndarray
    cell: np.ndarray
    mask: np.ndarray

    @property
    def count(self) -> int:
        return len(self.orientation)

    @staticmethod
    def empty() -> Candidates:
        return Candidates(np.zeros(0, np.int64), np.zeros((0, 3), np.int64), np.zeros(0, np.int64))

    def take(self, keep: np.ndarray | slice) -> Candidates:
        """The rows a (C,) bool mask, an index array or a slice selects."""
        return Candidates(
            take_rows(self.orientation, keep),
            take_rows(self.cell, keep),
            take_rows(self.mask, keep),
        )


def active_cups(mask: np.ndarray, n_cups: int) -> np.ndarray:
    """(C,) int64 bitmasks -> (C, n_cups) bool, bit i = cup i; column by column (a (C, 1)
    against (n,) broadcast runs a few values at a time: 0.8 ms for 56k two-cup masks)."""
    out = np.empty((mask.shape[0], n_cups), dtype=bool)
    for i in range(n_cups):
        out[:, i] = (mask >> i) & 1
    return out


def _sorted(orientation: np.ndarray, cell: np.ndarray, mask: np.ndarray) -> Candidates:
    """By orientation, then TCP cell (lexicographic): one argsort of a combined key when it
    fits in int64 (a fifth of a four-key lexsort's time), else the lexsort."""
    if orientation.size == 0:
        return Candidates(orientation, cell, mask)
    low, high = column_bounds(cell)
    dims = [int(d) for d in high - low + 1]
    if int(orientation.max() + 1) * dims[0] * dims[1] * dims[2] < 2**62:
        rel = cell - low
        key = ((orientation * dims[0] + rel[:, 0]) * dims[1] + rel[:, 1]) * dims[2] + rel[:, 2]
        order = np.argsort(key, kind="stable")
    else:
        order = np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0], orientation))
    return Candidates(take_rows(orientation, order), take_rows(cell, order), take_rows(mask, order))


def _in_same_domain(cell: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    return np.all((cell >= 0) & (cell < np.array(shape)), axis=1)


CANDIDATE_BYTES = 40 * 3
"""Bytes per candidate: orientation, cell and mask (40), and the copies of the final sort."""

MAX_SPARSE_TRIPLES = 200_000_000
"""Most (occupied cell, orientation, anchor cup) triples the sparse engine examines: about
15 s on one core. The real scene with the 16-cup array at 5 mm needs 3.5e7; beyond the limit
(e.g. that array at a 2.5 deg lattice, 124 000 orientations) the scene is refused up front."""

MAX_DENSE_MACS = 6e12
"""Most multiply-adds the dense engine's conv3d may take (orientations x output cells x
kernel taps x cup groups): about 30 s on the 2-core development machine. The real scene needs
1.1e12 with two_cup and 5.3e12 with four_cup at 5 mm; beyond it the scene is refused."""

MAX_CANDIDATES = 10_000_000
"""Most candidates an engine hands on, whatever the memory budget allows: the normal check and
the ranking after it cost about 1-2 us per candidate on the 2-core development machine, so
this keeps a plan within about 15 s. The heaviest documented workload, the 16-cup array on the
boxes bin seen from 0.55 m, has 5.0e6 (3 s). Issue #33's fuzz case that ran past 30 s was a
gripper case; grippers of that kind, whose 14-17e6 candidates on an 80 x 100 image the 2 GiB
budget (17.9e6) let through, took 17-21 s here: two cups 20 mm apart on a 2.5 deg lattice,
63 cups at a 6 mm pitch, 16 cups with one 1.9 m from the TCP and min_cups 1."""

MAX_LINEAR_CELLS = 2**62
"""Padded cell boxes beyond this cannot be indexed exactly in int64."""


def _cells(shape: tuple[int, int, int], pad: int) -> int:
    """Cells of ``shape`` padded by ``pad`` on every side, as an exact Python int."""
    return int(np.prod([int(s) + 2 * pad for s in shape], dtype=object))


def estimate_sparse_bytes(
    grid: VoxelGrid, n_orient: int, n_cups: int, h: int, max_bytes: int = 2**31
) -> int:
    """Memory the sparse engine needs: per-anchor work arrays, candidate output, and the
    padded occupancy table over the occupied cells' bounding box when that table fits in
    what the work arrays take anyway (otherwise occupancy is looked up in the sorted keys)."""
    pairs = grid.n_occupied * min(n_orient, 4096)
    work = pairs * 8 * 6 + n_cups * n_cups * n_orient * 8
    from planner.stages.scatter_loops import scatter_bytes

    scatter = scatter_bytes(grid.n_occupied, n_cups, max_bytes)
    if scatter:  # the scatter search needs no occupancy table
        return work + scatter + grid.n_occupied * 16
    padded = _cells(grid.occupied_bounds()[1], 2 * h) if grid.n_occupied else 0
    return work + (padded if padded <= _table_limit(work, max_bytes) else grid.n_occupied * 16)


def _table_limit(work_bytes: int, max_bytes: int) -> int:
    # A dense table is worth it while it costs no more than the work arrays (or 64 MiB), and
    # it must leave half the budget to them.
    return min(max(work_bytes, 2**26), max_bytes // 2)


def estimate_dense_bytes(grid: VoxelGrid, n_orient: int, h: int, chunk: int) -> int:
    """Memory the dense engine needs for one chunk of orientations (input, output, decode),
    over the bounding box of the occupied cells."""
    box = grid.occupied_bounds()[1]
    out_cells = _cells(box, h)
    in_cells = _cells(box, 2 * h)
    kernel = (2 * h + 1) ** 3
    return in_cells * 4 + min(chunk, max(n_orient, 1)) * (out_cells * 28 + kernel * 4)


class _Occupancy:
    """Occupancy of padded linear cell indices: a dense bool table when it is small, else the
    sorted keys of the occupied cells for a binary search (same answers, bounded memory)."""

    def __init__(self, lin_occupied: np.ndarray, n_cells: int, use_table: bool) -> None:
        self.keys = np.sort(lin_occupied)
        self.table: np.ndarray | None = None
        if use_table:
            self.table = np.zeros(n_cells, dtype=bool)
            self.table[lin_occupied] = True


def sparse_candidates(
    grid: VoxelGrid,
    offsets: np.ndarray,
    h: int,
    min_cups: int,
    same_domain: bool = False,
    max_bytes: int = 2**31,
) -> Candidates:
    """Bitmask engine. ``offsets``: (K, n, 3) int64 cup cells relative to the TCP cell."""
    n_orient, n_cups, _ = offsets.shape
    need = estimate_sparse_bytes(grid, n_orient, n_cups, h, max_bytes)
    if need > max_bytes:
        raise ResourceLimitError(
            f"sparse engine: needs about {need / 2**20:.0f} MiB for grid {list(grid.shape)} "
            f"with {grid.n_occupied} occupied cells and {n_orient} orientations, expected at "
            f"most max_memory_bytes = {max_bytes / 2**20:.0f} MiB; choose a larger voxel_size"
        )
    if grid.n_occupied == 0 or n_orient == 0 or n_cups < min_cups:
        return Candidates.empty()
    triples = grid.n_occupied * n_orient * (n_cups - min_cups + 1)
    if triples > MAX_SPARSE_TRIPLES:
        raise ResourceLimitError(
            f"sparse engine: {grid.n_occupied} occupied cells x {n_orient} orientations x "
            f"{n_cups - min_cups + 1} anchor cups = {triples:.3g} lookups, expected at most "
            f"{MAX_SPARSE_TRIPLES:.3g}; choose a larger angle_step_deg or voxel_size"
        )
    # Work over the occupied cells' bounding box, so a far stray cell costs no memory.
    base, box = grid.occupied_bounds()
    pshape = np.array(box, dtype=np.int64) + 4 * h
    n_cells = _cells(box, 2 * h)
    if n_cells > MAX_LINEAR_CELLS:
        raise ResourceLimitError(
            f"sparse engine: the occupied cells span {list(box)} cells padded by {4 * h}, "
            f"{n_cells:.3g} in all, expected at most {MAX_LINEAR_CELLS:.3g}; choose a larger "
            "voxel_size"
        )
    rel = grid.occupied - base
    strides = np.array([pshape[1] * pshape[2], pshape[2], 1], dtype=np.int64)
    lin_o = (rel + 2 * h) @ strides
    work = grid.n_occupied * min(n_orient, 4096) * 8 * 6
    from planner.stages.scatter_loops import scatter_bytes

    scatter = scatter_bytes(grid.n_occupied, n_cups, max_bytes) > 0
    occ = _Occupancy(lin_o, n_cells, not scatter and n_cells <= _table_limit(work, max_bytes))
    by_memory = max_bytes // CANDIDATE_BYTES
    max_out = min(by_memory, MAX_CANDIDATES)
    table = occ.table if occ.table is not None else np.zeros(0, dtype=bool)
    # Orientations whose cups sit alike relative to cup 0, once rounded to cells, have the
    # same hits shifted by cup 0's offset: each such layout is searched once (two cups on the
    # real scene: 1152 orientations, 174 layouts; the 16-cup array has none alike).
    from_cup0 = offsets - offsets[:, :1]
    first, layout_of = _layouts(from_cup0, h)
    alike = len(first) < n_orient
    searched = np.ascontiguousarray(from_cup0[first] if alike else offsets, dtype=np.int64)
    occupied = (lin_o, np.ascontiguousarray(grid.occupied, dtype=np.int64), table, occ.keys)
    found = _hits(
        occupied, (np.ascontiguousarray(searched @ strides), searched), min_cups, max_out, scatter
    )
    kl, cell, bits, over = _per_orientation(found, layout_of, offsets, max_out) if alike else found
    # Many-cup grippers can anchor several candidates per (cell, orientation): the output,
    # not only the work arrays, must stay within the budget.
    if over:
        mib = max_out * CANDIDATE_BYTES / 2**20
        limit = (
            f"max_memory_bytes = {max_bytes / 2**20:.0f} MiB"
            if by_memory <= MAX_CANDIDATES
            else f"{MAX_CANDIDATES}, what the normal check and the ranking take in about 15 s"
        )
        raise ResourceLimitError(
            f"sparse engine: more than {max_out} candidates ({mib:.0f} MiB) for "
            f"{grid.n_occupied} occupied cells, {n_orient} orientations and {n_cups} cups, "
            f"expected at most {limit}; choose a larger voxel_size or fewer orientations (a "
            "larger angle_step_deg), or a gripper with fewer cups or a smaller reach"
        )
    if not kl.size:
        return Candidates.empty()
    orientation, mask = kl, bits
    if same_domain:
        keep = _in_same_domain(cell, grid.shape)
        orientation, cell, mask = orientation[keep], cell[keep], mask[keep]
    # Already by orientation, then TCP cell (the kernel merges its runs).
    return Candidates(orientation, cell, mask)


def _layouts(rel: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of (K, n, 3) cup offsets relative to cup 0 (each component within
    [-2h, 2h]): one orientation of each, and each orientation's layout. As one int64 key per
    row when it fits (a sort of K integers; numpy's row-wise unique sorts void records, 1.4 ms
    for 1152 orientations); beyond that (many cups) every orientation is its own layout."""
    k, n, _ = rel.shape
    base = 4 * h + 1
    if (n - 1) * 3 * math.log2(base) < 62:
        digits = (rel[:, 1:].reshape(k, -1) + 2 * h).astype(np.int64)
        key = np.zeros(k, np.int64)
        for col in range(digits.shape[1]):
            key = key * base + digits[:, col]
        _, first, layout_of = np.unique(key, return_index=True, return_inverse=True)
    else:  # many cups: layouts are hardly ever alike, each orientation is its own
        first = layout_of = np.arange(k, dtype=np.int64)
    return first, layout_of.reshape(-1)


PARALLEL_MIN_LOOKUPS = 400_000
"""Fewest anchor look-ups (occupied cells x anchor cups x orientations) per slice of the hit
search (planner/compute/threads.py), a few milliseconds: the real scene's two-cup search (128k) took
1.5 ms in one thread and 1.8 in two, `make run`'s bin's (494k) 4.5 and 5.3."""


def _hits(
    occupied: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    cups: tuple[np.ndarray, np.ndarray],
    min_cups: int,
    max_out: int,
    scatter: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """:func:`planner.stages.engines_loops.anchored_hits`, or with ``scatter``
    :func:`planner.stages.scatter_loops.scatter_hits` (the same hits), over slices of the
    orientations in threads, joined in orientation order: the same hits in the same order as
    one search. ``occupied``: its (lin_o, cells_o, table, keys); ``cups``: its (off_lin,
    offsets), whose rows are the orientations.

    Each slice may find ``max_out`` divided among the slices (so that the threads together
    stay within the memory budget); a slice that finds more sends the whole search to one
    thread, which decides against ``max_out`` itself."""
    from planner.stages.engines_loops import anchored_hits
    from planner.stages.scatter_loops import scatter_hits

    lin_o, cells_o, table, keys = occupied
    off_lin, offsets = cups
    n = off_lin.shape[0]
    per_orientation = max(lin_o.size * (off_lin.shape[1] - min_cups + 1), 1)
    min_chunk = -(-PARALLEL_MIN_LOOKUPS // per_orientation)
    slices = split(n, min_chunk)
    cap = max_out // len(slices)

    def search(a: int, b: int, limit: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        if scatter:
            return scatter_hits(lin_o, cells_o, off_lin[a:b], offsets[a:b], min_cups, limit)
        return anchored_hits(
            lin_o, cells_o, off_lin[a:b], offsets[a:b], table, keys, min_cups, limit
        )

    def run(a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        k, cell, bits, over = search(a, b, cap)
        return k + a, cell, bits, over

    if len(slices) > 1:
        parts = map_slices(run, n, min_chunk)
        if not any(p[3] for p in parts):
            return (
                np.concatenate([p[0] for p in parts]),
                np.concatenate([p[1] for p in parts]).reshape(-1, 3),
                np.concatenate([p[2] for p in parts]),
                False,
            )
    return search(0, n, max_out)


def _per_orientation(
    found: tuple[np.ndarray, np.ndarray, np.ndarray, bool],
    layout_of: np.ndarray,
    offsets: np.ndarray,
    max_out: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """The hits of every orientation from those of its layout (cup 0 at the origin): the
    layout's TCP cells less the orientation's cup-0 offset, in the layout's order (a shift
    keeps the lexicographic order), orientation by orientation."""
    ul, cell_u, bits_u, over = found
    n_layouts = int(layout_of.max()) + 1
    seg_len = np.bincount(ul, minlength=n_layouts)
    seg_start = np.concatenate([[0], np.cumsum(seg_len)[:-1]])
    lens = seg_len[layout_of]
    total = int(lens.sum())
    if over or total > max_out:
        return ul[:0], cell_u[:0], bits_u[:0], True
    orientation = np.repeat(np.arange(len(layout_of), dtype=np.int64), lens)
    out_start = np.cumsum(lens) - lens
    idx = np.arange(total, dtype=np.int64) + np.repeat(seg_start[layout_of] - out_start, lens)
    cells = take_rows(cell_u, idx) - take_rows(offsets[:, 0], orientation)
    return orientation, cells, take_rows(bits_u, idx), False


def decode_decimal(values: np.ndarray, n_digits: int) -> np.ndarray:
    """Algorithm 4 on conv results of a group of ``n_digits`` decimal-coded cups.

    ``values`` (...,) float -> (..., n_digits) int64 activations. The paper takes
    floor(round(v * 10^i, 6)) mod 10 for digit i; this reads the same digits from the exact
    integer rint(v * 10^n), which float32 rounding cannot push across a digit boundary.
    """
    code = np.rint(np.asarray(values, dtype=np.float64) * 10.0**n_digits).astype(np.int64)
    powers = 10 ** np.arange(n_digits - 1, -1, -1, dtype=np.int64)
    return (code[..., None] // powers) % 10


def dense_candidates(
    grid: VoxelGrid,
    offsets: np.ndarray,
    h: int,
    min_cups: int,
    same_domain: bool = False,
    chunk: int = 64,
    max_bytes: int = 2**31,
) -> Candidates:
    """The paper's engine: torch conv3d with decimal cup-ID kernels, orientations in chunks."""
    import torch

    n_orient, n_cups, _ = offsets.shape
    chunk = max(1, min(chunk, n_orient))
    need = estimate_dense_bytes(grid, n_orient, h, chunk)
    if need > max_bytes:
        raise ResourceLimitError(
            f"dense engine: needs about {need / 2**20:.0f} MiB for grid {list(grid.shape)} "
            f"padded by {2 * h} cells and {chunk} orientations per chunk, expected at most "
            f"max_memory_bytes = {max_bytes / 2**20:.0f} MiB; use the sparse engine or a "
            "larger voxel_size"
        )
    if grid.n_occupied == 0 or n_orient == 0 or n_cups < min_cups:
        return Candidates.empty()
    n_groups = -(-n_cups // DECIMAL_GROUP)
    macs = float(n_orient) * _cells(grid.occupied_bounds()[1], h) * (2 * h + 1) ** 3 * n_groups
    if macs > MAX_DENSE_MACS:
        raise ResourceLimitError(
            f"dense engine: {n_orient} orientations x {(2 * h + 1)}^3 kernels x {n_groups} cup "
            f"group(s) over grid {list(grid.occupied_bounds()[1])} padded by {2 * h} take "
            f"{macs:.3g} multiply-adds, expected at most {MAX_DENSE_MACS:.3g}; use the sparse "
            "engine (same candidates) or a larger voxel_size"
        )
    # The conv runs over the occupied cells' bounding box only; cells are shifted back below.
    base, box = grid.occupied_bounds()
    vol = np.zeros(tuple(s + 4 * h for s in box), dtype=np.float32)
    vol[tuple((grid.occupied - base + 2 * h).T)] = 1.0
    x = torch.from_numpy(vol)[None, None]
    out_shape = tuple(s + 2 * h for s in box)
    groups = [slice(g, min(g + DECIMAL_GROUP, n_cups)) for g in range(0, n_cups, DECIMAL_GROUP)]
    out_k, out_cell, out_mask = [], [], []
    found = 0
    with torch.no_grad():
        for k0 in range(0, n_orient, chunk):
            ks = slice(k0, min(n_orient, k0 + chunk))
            mask = np.zeros((ks.stop - ks.start, *out_shape), dtype=np.int64)
            for g in groups:
                weight = torch.from_numpy(decimal_kernels(offsets[ks], h, g))
                res = torch.nn.functional.conv3d(x, weight)[0].numpy()
                nz = np.nonzero(res > 0)
                digits = decode_decimal(res[nz], g.stop - g.start)
                bits = digits << np.arange(g.start, g.stop, dtype=np.int64)
                mask[nz] |= np.bitwise_or.reduce(bits, axis=1)
            hits = np.nonzero(np.bitwise_count(mask) >= min_cups)
            found += hits[0].size
            if found > MAX_CANDIDATES:
                raise ResourceLimitError(
                    f"dense engine: more than {MAX_CANDIDATES} candidates for "
                    f"{grid.n_occupied} occupied cells, {n_orient} orientations and {n_cups} "
                    f"cups, expected at most {MAX_CANDIDATES}, what the normal check and the "
                    "ranking take in about 15 s; choose a larger voxel_size or angle_step_deg, "
                    "or a gripper with fewer cups or a smaller reach"
                )
            out_k.append(hits[0] + k0)
            # Output index j of a valid conv over the 2h-padded grid is TCP cell j - h.
            out_cell.append(np.stack(hits[1:], axis=1) - h + base)
            out_mask.append(mask[hits])
    orientation = np.concatenate(out_k).astype(np.int64)
    cell = np.concatenate(out_cell).astype(np.int64)
    masks = np.concatenate(out_mask).astype(np.int64)
    if same_domain:
        keep = _in_same_domain(cell, grid.shape)
        orientation, cell, masks = orientation[keep], cell[keep], masks[keep]
    return _sorted(orientation, cell, masks)
