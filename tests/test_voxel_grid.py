import numpy as np
import pytest

from planner import ResourceLimitError
from planner.stages.voxel_grid import voxelize


def test_shape_and_threshold() -> None:
    rng = np.random.default_rng(0)
    # 11 points in one cell, 10 in another, 3 in a third.
    # Points well inside their cells; the first point pins the minimum bound at the origin.
    a = np.concatenate([np.zeros((1, 3)), rng.uniform(0.0005, 0.0045, (10, 3))])
    b = rng.uniform(0.0005, 0.0045, (10, 3)) + [0.02, 0, 0]
    c = rng.uniform(0.0005, 0.0045, (3, 3)) + [0, 0.010, 0]
    pts = np.concatenate([a, b, c])
    g = voxelize(pts, 0.005, 10)
    lo, hi = pts.min(0), pts.max(0)
    assert g.shape == tuple(int(s) for s in np.floor((hi - lo) / 0.005) + 1)
    assert g.n_occupied == 1  # only the cell with more than 10 points
    assert g.counts.tolist() == [11]
    assert np.allclose(g.origin, lo)
    centre = g.centers(g.occupied[0])
    assert np.all(np.abs(centre - (lo + 0.0025)) < 1e-9)
    assert voxelize(pts, 0.005, 2).n_occupied == 3
    dense = g.dense()
    assert dense.shape == g.shape and dense.sum() == 1


def test_empty_points() -> None:
    g = voxelize(np.zeros((0, 3)), 0.005, 10)
    assert g.n_occupied == 0


def test_too_many_cells_refused_with_size() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [100.0, 100.0, 100.0]])
    with pytest.raises(ResourceLimitError, match="cells"):
        voxelize(pts, 1e-5, 10)


def test_a_far_spike_stretches_the_box_but_costs_nothing() -> None:
    rng = np.random.default_rng(1)
    cluster = rng.uniform(0.0005, 0.0045, (20, 3)) + 0.7
    pts = np.concatenate([cluster, [[50.0, -30.0, 99.0]], [[0.0, 0.0, 1e-4]]])
    g = voxelize(pts, 0.005, 10)
    assert g.n_cells > 10**12  # a dense grid of this box could not be allocated
    assert g.n_occupied == 1 and g.counts.tolist() == [20] and g.largest_cell_points == 20
    base, box = g.occupied_bounds()
    assert box == (1, 1, 1) and np.allclose(g.centers(base), cluster.mean(0), atol=0.003)
    with pytest.raises(ResourceLimitError, match="dense voxel grid"):
        g.dense()


def test_centers_are_the_formula_for_any_leading_shape_and_refuse_other_shapes() -> None:
    g = voxelize(np.random.default_rng(4).uniform(0, 0.2, (500, 3)), 0.005, 0)
    idx = np.random.default_rng(5).integers(0, 40, (7, 5, 3))
    assert np.array_equal(g.centers(idx), g.origin + (idx.astype(np.float64) + 0.5) * 0.005)
    assert g.centers(idx[0, 0]).shape == (3,)
    with pytest.raises(ValueError, match="expected"):
        g.centers(np.zeros((3, 2), np.int64))
