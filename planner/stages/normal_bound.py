"""A bound of the normal check: the approach directions that some affordable point near a place
could pass, so that a cup that cannot pass fails without its nearest-point search.

Most kernel hits die in the normal check (92 % on a generated boxes bin), and of the cups that
fail, most have no point within contact_tol whose normal faces the approach at all: the cup sits
on a face tilted away from it. The bound finds those cups with one look-up. Space is cut in
cubes a hair over contact_tol wide; a cube holds a bit per sampled approach direction, set when
some point in the cube or in one of its 26 neighbours could pass for that direction. A point
within contact_tol of a cup centre lies in the centre's cube or a neighbour, so a clear bit
means that the nearest point, whichever it is, fails. A set bit decides nothing: the exact
search runs. The check's answers are the same with the bound as without it.

Testing every point against every direction would cost as much as the searches it saves, so
the points are grouped by normal (an octahedral map, bins of about 2.5 deg), and a group could
pass for a direction when its mean normal is within normal_tol plus the group's spread of the
reversed approach (the triangle inequality of angles, with margins for rounding). Normals that
are not unit length are tested one by one, with the check's own expression.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.compute.cube_grid import cube_grid

MAX_BOUND_WORDS = 2**22
"""Most 64-bit words (32 MiB) the bound may take; points spread wider, or far more directions,
go without it (the check answers the same)."""

BOUND_MIN_CANDIDATES_PER_POINT = 2.0
"""Kernel hits per affordable point below which the plan goes without the bound. Building it
costs 50-90 ns a point; it saves a search (0.4-1 us) for 10-80 % of the hits, depending on
the scene: measured on bins with 2-5 hits a point, it saved 2-15x its cost (4-80 ms for
2.5-6 ms), and on the real scene with two cups (0.9 a point) it cost 1.2 ms to save 0.4."""

UNIT_SLACK = 1e-6
"""How far from 1 a normal's length may be for it to be grouped; others are tested exactly."""


@dataclass(frozen=True)
class NormalBound:
    """Approach directions that may pass, per cube.

    Attributes:
        words: (cubes, W) uint64, bit d (word d // 64) set when a point within one cube of
            this one could pass for direction d; a clear bit rules the direction out.
        column: (K,) int64, each orientation's direction d.
        lo: (3,) metres, the origin of cube (0, 0, 0). dims: (3,) cubes per axis.
        cube: metres, the cubes' edge (a hair over contact_tol).
    """

    words: np.ndarray
    column: np.ndarray
    lo: np.ndarray
    dims: np.ndarray
    cube: float

    def as_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """The bound as the compiled check takes it."""
        return self.words, self.column, self.lo, self.dims, self.cube


NO_BOUND = (
    np.zeros((0, 1), np.uint64),
    np.zeros(0, np.int64),
    np.zeros(3),
    np.ones(3, np.int64),
    1.0,
)
"""What the compiled check takes when there is no bound."""


def normal_bound(
    points: np.ndarray,
    normals: np.ndarray,
    approaches: np.ndarray,
    contact_tol: float,
    cos_tol: float,
    direction: np.ndarray | None = None,
    max_bytes: float = 16 * MAX_BOUND_WORDS,
) -> NormalBound | None:
    """The bound for (N, 3) points (metres) and their (N, 3) normals, and (K, 3) unit approach
    axes of the orientations (``direction``: (K,) their lattice index, which spares finding
    the distinct axes); ``cos_tol`` as :class:`planner.stages.normal_check.NormalRule` gives it.
    None when there are no points, or when its words would pass :data:`MAX_BOUND_WORDS`
    or, with the copy that the dilation makes, ``max_bytes``."""
    from planner.stages.normal_bound_loops import dilate, direction_bits

    if not len(points) or not len(approaches):
        return None
    directions, column = _directions(approaches, direction)
    n_words = (len(directions) + 63) // 64
    cube = contact_tol * (1 + 1e-9)
    grid = cube_grid(points, cube)
    if grid is None:
        return None
    # One cube of margin: a centre beside the outermost points still finds their bits.
    lo, dims = grid[0] - cube, grid[1] + 2
    words = float(np.prod(dims)) * n_words
    if words > MAX_BOUND_WORDS or 16 * words > max_bytes:
        return None
    bits = direction_bits(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64),
        directions,
        _reach(cos_tol),
        cos_tol,
        UNIT_SLACK,
        lo,
        dims,
        cube,
    )
    return NormalBound(dilate(bits, dims), column, lo, dims, cube)


def _directions(
    approaches: np.ndarray, direction: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The distinct (D, 3) approach axes and the (K,) int64 one of each orientation.
    Orientations that differ only in yaw share their axis, and ``direction`` (K,) names it
    when given (a lattice index); the axes are compared to be sure."""
    approaches = np.ascontiguousarray(approaches, dtype=np.float64)
    if direction is not None:
        _, first, column = np.unique(direction, return_index=True, return_inverse=True)
        column = column.ravel().astype(np.int64)
        if np.array_equal(approaches[first][column], approaches):
            return approaches[first], column
    axes, column = np.unique(approaches, axis=0, return_inverse=True)
    return np.ascontiguousarray(axes), column.ravel().astype(np.int64)


def _reach(cos_tol: float) -> float:
    """Radians between a grouped unit normal's reverse and an approach beyond which the check
    fails: -n . a >= cos_tol for |n| within UNIT_SLACK of 1, widened by 1e-7 for rounding."""
    scale = 1 + UNIT_SLACK if cos_tol >= 0 else 1 - UNIT_SLACK
    return math.acos(min(max(cos_tol / scale, -1.0), 1.0)) + 1e-7
