"""The written-out reductions, the row takes and the counting sort answer as the numpy calls
they replace, bit for bit: on random arrays, with NaN, ties and empty buckets."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.compute.bucket_order import bucket_counts, bucket_order
from planner.compute.cube_grid import cube_grid, cube_keys
from planner.compute.short_axes import column_bounds, lengths, take_rows, true_pixels
from planner.stages.voxel_grid import voxelize


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), seed=st.integers(0, 2**31 - 1), nan=st.booleans())
def test_column_bounds_and_lengths_are_numpys(n: int, seed: int, nan: bool) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-6, 6)
    if nan:
        a[rng.integers(0, n), rng.integers(0, 3)] = np.nan
    lo, hi = column_bounds(a)
    assert np.array_equal(lo, a.min(axis=0), equal_nan=True)
    assert np.array_equal(hi, a.max(axis=0), equal_nan=True)
    assert np.array_equal(lengths(a), np.linalg.norm(a, axis=-1), equal_nan=True)
    ints = rng.integers(-50, 50, size=(n, 3))
    ilo, ihi = column_bounds(ints)
    assert ilo.dtype == ints.dtype and np.array_equal(ilo, ints.min(axis=0))
    assert np.array_equal(ihi, ints.max(axis=0))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 500), buckets=st.integers(1, 40), seed=st.integers(0, 2**31 - 1))
def test_bucket_order_is_the_stable_argsort(n: int, buckets: int, seed: int) -> None:
    keys = np.random.default_rng(seed).integers(0, buckets, size=n).astype(np.int64)
    order, starts = bucket_order(keys, buckets)
    assert np.array_equal(order, np.argsort(keys, kind="stable"))
    counts = np.bincount(keys, minlength=buckets)
    assert np.array_equal(starts, np.concatenate([[0], np.cumsum(counts)]))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 500), buckets=st.integers(1, 40), seed=st.integers(0, 2**31 - 1))
def test_bucket_counts_are_numpys_unique(n: int, buckets: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    keys = rng.integers(0, buckets, size=n).astype(np.int64)
    got, counts = bucket_counts(keys, buckets)
    want, want_counts = np.unique(keys, return_counts=True)
    assert np.array_equal(got, want) and np.array_equal(counts, want_counts)
    with pytest.raises(ValueError, match="outside"):
        bucket_counts(np.array([0, buckets], np.int64), buckets)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 400), seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([1e-3, 1.0]))
def test_cube_keys_are_the_numpy_formula(n: int, seed: int, scale: float) -> None:
    """The compiled keys against numpy's floor, clip and row-major index, with points on the
    far faces of the box (which rounding may push one cube past and the clip brings back)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, size=(n, 3)) * scale
    cube = float(rng.uniform(0.01, 0.3)) * scale
    grid = cube_grid(pts, cube)
    assert grid is not None
    lo, dims = grid
    g = [
        np.minimum(np.floor((pts[:, j] - lo[j]) / cube).astype(np.int64), dims[j] - 1)
        for j in range(3)
    ]
    want = (g[0] * dims[1] + g[1]) * dims[2] + g[2]
    assert np.array_equal(cube_keys(pts, lo, dims, cube), want)


def test_counted_and_sorted_voxel_grids_agree(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The dense count (small grids) and the sort of cell keys (large ones) give one grid."""
    import planner.stages.voxel_grid as vg

    pts = np.random.default_rng(3).uniform(0, 0.2, size=(5000, 3))
    counted = voxelize(pts, 0.005, 2)
    monkeypatch.setattr(vg, "DENSE_COUNT_CELLS", 0)
    sorted_ = voxelize(pts, 0.005, 2)
    assert np.array_equal(counted.occupied, sorted_.occupied)
    assert np.array_equal(counted.counts, sorted_.counts)
    assert counted.largest_cell_points == sorted_.largest_cell_points


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 300), seed=st.integers(0, 2**31 - 1))
def test_take_rows_is_indexing(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    arrays = (
        rng.random(n),
        rng.random((n, 3)),
        rng.random((n, 3, 3)),
        rng.random((n, 2)) > 0.5,
        rng.integers(-9, 9, (n, 3)),
    )
    mask = rng.random(n) > 0.4
    index = rng.integers(0, max(n, 1), int(rng.integers(0, 2 * n + 1))) if n else np.zeros(0, int)
    for a in arrays:
        for sel in (mask, index, slice(1, None, 2), np.flatnonzero(mask)):
            got = take_rows(a, sel)
            assert got.dtype == a.dtype and np.array_equal(got, a[sel])


def test_take_rows_refuses_a_mask_of_another_length() -> None:
    with pytest.raises(IndexError, match="mask of shape"):
        take_rows(np.zeros((5, 3)), np.ones(4, dtype=bool))


@settings(max_examples=40, deadline=None)
@given(h=st.integers(0, 40), w=st.integers(0, 40), seed=st.integers(0, 2**31 - 1))
def test_true_pixels_are_numpys_nonzero(h: int, w: int, seed: int) -> None:
    mask = np.random.default_rng(seed).random((h, w)) > 0.6
    flat, rows, cols = true_pixels(mask)
    assert np.array_equal(flat, np.flatnonzero(mask))
    ref = np.nonzero(mask)
    assert rows.dtype == ref[0].dtype and np.array_equal(rows, ref[0])
    assert np.array_equal(cols, ref[1])
