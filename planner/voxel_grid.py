"""Stage 2: the binary voxel grid of the affordable points (paper section 5.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.errors import ResourceLimitError


@dataclass(frozen=True)
class VoxelGrid:
    """A binary occupancy grid stored sparsely.

    Attributes:
        origin: (3,) metres, the minimum bound of the points (corner of cell (0, 0, 0)).
        voxel_size: metres, edge of a cell.
        shape: (3,) cells per axis, floor((max - min) / l) + 1.
        occupied: (M, 3) int64 indices of the cells holding more than the minimum point count,
            in lexicographic order.
        counts: (M,) int64 points in each occupied cell.
        cell_of_point: (N,) int64 linear cell index of every input point (row-major over shape).
    """

    origin: np.ndarray
    voxel_size: float
    shape: tuple[int, int, int]
    occupied: np.ndarray
    counts: np.ndarray
    cell_of_point: np.ndarray

    @property
    def n_occupied(self) -> int:
        return int(self.occupied.shape[0])

    def centers(self, index: np.ndarray) -> np.ndarray:
        """Cell centres, metres: (..., 3) int indices -> (..., 3) float64."""
        return self.origin + (np.asarray(index, dtype=np.float64) + 0.5) * self.voxel_size

    def dense(self) -> np.ndarray:
        """The grid as a dense (X, Y, Z) float32 array of 0 and 1."""
        v = np.zeros(self.shape, dtype=np.float32)
        if self.n_occupied:
            v[tuple(self.occupied.T)] = 1.0
        return v


def voxelize(
    points: np.ndarray, voxel_size: float, min_points: int, max_cells: int = 2**40
) -> VoxelGrid:
    """Bin (N, 3) metres into cubic cells of ``voxel_size`` from the points' minimum bound.

    A cell is occupied when it holds more than ``min_points`` points. Refuses, with the size it
    would need, a grid whose cell count exceeds ``max_cells`` (linear indices must stay exact).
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
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    shape_f = np.floor((hi - lo) / voxel_size) + 1
    n_cells = float(np.prod(shape_f))
    if n_cells > max_cells:
        raise ResourceLimitError(
            f"voxel grid: found {shape_f.astype(np.int64).tolist()} = {n_cells:.3g} cells at "
            f"voxel_size {voxel_size * 1000:.3g} mm, expected at most {max_cells:.3g}; "
            "choose a larger voxel_size"
        )
    shape = tuple(int(s) for s in shape_f)
    idx = np.floor((points - lo) / voxel_size).astype(np.int64)
    # The maximum point lands exactly on floor((max-min)/l); rounding can push it one past.
    np.minimum(idx, np.array(shape) - 1, out=idx)
    lin = (idx[:, 0] * shape[1] + idx[:, 1]) * shape[2] + idx[:, 2]
    cells, counts = np.unique(lin, return_counts=True)
    keep = counts > min_points
    cells = cells[keep]
    occ = np.stack(np.unravel_index(cells, shape), axis=1).astype(np.int64)
    return VoxelGrid(lo, voxel_size, shape, occ, counts[keep].astype(np.int64), lin)  # type: ignore[arg-type]
