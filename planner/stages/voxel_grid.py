"""Stage 2: the binary voxel grid of the affordable points (paper section 5.3).

The grid is stored sparsely, as the keys of its occupied cells: a far or near depth spike
stretches the bounding box of the points (``shape``) but adds no occupied cell (one stray point
never fills a cell), so it costs nothing. Engines that need a dense array build it over the
bounding box of the occupied cells only (:meth:`VoxelGrid.occupied_bounds`), under their
memory budget.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.compute.bucket_order import bucket_counts
from planner.compute.cube_grid import cube_keys
from planner.compute.short_axes import column_bounds
from planner.errors import ResourceLimitError

MAX_GRID_CELLS = 2**62
"""The points' bounding box may span at most this many cells (cell keys are exact int64);
at 5 mm that is a cube of about 8 km, far beyond any depth image that passes validation."""


DENSE_COUNT_CELLS = 2**22
"""Grids of at most this many cells count their points in a dense array (32 MiB at most);
larger ones (a far outlier) sort the cell keys instead."""


@dataclass(frozen=True)
class VoxelGrid:
    """A binary occupancy grid stored sparsely.

    Attributes:
        origin: (3,) metres, the minimum bound of the points (corner of cell (0, 0, 0)).
        voxel_size: metres, edge of a cell.
        shape: (3,) cells per axis, floor((max - min) / l) + 1 (the points' bounding box; only
            a number, never allocated).
        occupied: (M, 3) int64 indices of the cells holding more than the minimum point count,
            in lexicographic order.
        counts: (M,) int64 points in each occupied cell.
        cell_of_point: (N,) int64 linear cell index of every input point (row-major over shape).
        largest_cell_points: points in the fullest cell, occupied or not.
    """

    origin: np.ndarray
    voxel_size: float
    shape: tuple[int, int, int]
    occupied: np.ndarray
    counts: np.ndarray
    cell_of_point: np.ndarray
    largest_cell_points: int = 0

    @property
    def n_occupied(self) -> int:
        return int(self.occupied.shape[0])

    @property
    def n_cells(self) -> int:
        """Cells in the bounding box of the points (a Python int: it may be huge)."""
        return int(np.prod([int(s) for s in self.shape], dtype=object))

    def centers(self, index: np.ndarray) -> np.ndarray:
        """Cell centres, metres: (..., 3) int indices -> (..., 3) float64. Column by column,
        the same operations: numpy broadcasts a tall (N, 3) against the (3,) origin a few
        values at a time (2.8 ms for 56k cells, 0.4 this way)."""
        index = np.asarray(index)
        if index.ndim == 0 or index.shape[-1] != 3:
            raise ValueError(f"cell indices: found shape {index.shape}, expected (..., 3)")
        flat = index.reshape(-1, 3)
        out = np.empty(flat.shape, np.float64)
        for j in range(3):
            out[:, j] = self.origin[j] + (flat[:, j].astype(np.float64) + 0.5) * self.voxel_size
        return out.reshape(index.shape)

    def occupied_bounds(self) -> tuple[np.ndarray, tuple[int, int, int]]:
        """(3,) int64 lowest occupied index per axis and the (3,) shape of the occupied cells'
        bounding box; ((0, 0, 0), (0, 0, 0)) when nothing is occupied."""
        if self.n_occupied == 0:
            return np.zeros(3, np.int64), (0, 0, 0)
        lo, hi = column_bounds(self.occupied)
        sx, sy, sz = (int(v) for v in hi - lo + 1)
        return lo.astype(np.int64), (sx, sy, sz)

    def dense(self, max_cells: int = 2**31) -> np.ndarray:
        """The grid as a dense (X, Y, Z) float32 array of 0 and 1, over the whole ``shape``.

        Refuses (before allocating) a grid of more than ``max_cells`` cells.
        """
        if self.n_cells > max_cells:
            raise ResourceLimitError(
                f"dense voxel grid: found {list(self.shape)} = {self.n_cells:.3g} cells, "
                f"expected at most {max_cells:.3g}; use occupied_bounds() for the occupied part"
            )
        v = np.zeros(self.shape, dtype=np.float32)
        if self.n_occupied:
            v[tuple(self.occupied.T)] = 1.0
        return v


def voxelize(
    points: np.ndarray, voxel_size: float, min_points: int, max_cells: int = MAX_GRID_CELLS
) -> VoxelGrid:
    """Bin (N, 3) metres into cubic cells of ``voxel_size`` from the points' minimum bound.

    A cell is occupied when it holds more than ``min_points`` points. Only the cells that hold
    points are counted (unique cell keys), so the cost is O(N log N) whatever the extent.
    Refuses, with the size it would need, points whose bounding box spans more than
    ``max_cells`` cells (cell keys must stay exact in int64).
    """
    if points.shape[0] == 0:
        return VoxelGrid(
            np.zeros(3),
            voxel_size,
            (0, 0, 0),
            np.zeros((0, 3), np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
        )
    lo, hi = column_bounds(points)
    with np.errstate(over="ignore", invalid="ignore"):
        shape_f = np.floor((hi - lo) / voxel_size) + 1
    n_cells = float(np.prod(shape_f))
    if not np.isfinite(n_cells) or n_cells > max_cells:
        raise ResourceLimitError(
            f"voxel grid: found {shape_f.tolist()} = {n_cells:.3g} cells at "
            f"voxel_size {voxel_size * 1000:.3g} mm, expected at most {max_cells:.3g}; "
            "choose a larger voxel_size"
        )
    shape = (int(shape_f[0]), int(shape_f[1]), int(shape_f[2]))
    # The maximum point lands exactly on floor((max-min)/l); rounding can push it one past,
    # which cube_keys clips.
    lin = cube_keys(points, lo, np.array(shape), voxel_size)
    if n_cells <= DENSE_COUNT_CELLS:
        # The same sorted cells and counts as np.unique, by counting.
        cells, counts = bucket_counts(lin, int(n_cells))
    else:
        cells, counts = np.unique(lin, return_counts=True)
    keep = counts > min_points
    occ = np.stack(np.unravel_index(cells[keep], shape), axis=1).astype(np.int64)
    return VoxelGrid(
        lo,
        voxel_size,
        shape,
        occ,
        counts[keep].astype(np.int64),
        lin,
        int(counts.max()),
    )
