"""The console's drawing geometry (console/screen/geometry.py), without viser."""

from __future__ import annotations

import numpy as np
import pytest

from console.screen.geometry import circle_segments, disc_basis, most_cups_per_cell


def _brute(cells: np.ndarray, counts: np.ndarray) -> list[tuple[tuple[int, ...], int]]:
    best: dict[tuple[int, ...], int] = {}
    for c, n in zip(map(tuple, cells.tolist()), counts.tolist(), strict=True):
        best[c] = max(best.get(c, -1), n)
    return sorted(best.items())


@pytest.mark.parametrize("spread", [6, 4000])  # a dense table, and the sorted path
def test_most_cups_per_cell_keeps_each_cell_once_with_its_strongest_hit(spread: int) -> None:
    rng = np.random.default_rng(3)
    cells = rng.integers(-spread // 2, spread, (3000, 3))  # negative: the padded TCP domain
    counts = rng.integers(0, 17, 3000)
    got_cells, got_counts = most_cups_per_cell(cells, counts)
    want = _brute(cells, counts)
    assert len(got_cells) == len(want)
    if spread == 6:  # 3000 hits on at most 9**3 cells: repeats were folded
        assert len(want) < len(cells)
    assert [tuple(c) for c in got_cells.tolist()] == [c for c, _ in want]
    assert got_counts.tolist() == [n for _, n in want]
    empty_cells, empty_counts = most_cups_per_cell(np.zeros((0, 3), int), np.zeros(0, int))
    assert empty_cells.shape == (0, 3) and empty_counts.shape == (0,)


def test_circle_segments_are_closed_rims_around_each_axis() -> None:
    rng = np.random.default_rng(4)
    centers = rng.normal(size=(7, 3))
    axes = rng.normal(size=(7, 3))
    axes[0] = (5.0, 0.0, 0.0)  # along x: the basis switches to y
    segs = circle_segments(centers, axes, 0.02, 12)
    assert segs.shape == (7 * 12, 2, 3)
    rims = segs.reshape(7, 12, 2, 3)
    unit = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    for k in range(7):
        pts = rims[k, :, 0]
        assert np.allclose(np.linalg.norm(pts - centers[k], axis=1), 0.02)
        assert np.allclose((pts - centers[k]) @ unit[k], 0.0, atol=1e-12)
        # Each segment ends where the next begins, and the last closes the rim.
        assert np.allclose(rims[k, :-1, 1], rims[k, 1:, 0])
        assert np.allclose(rims[k, -1, 1], rims[k, 0, 0])
        # The rim starts on the same basis vector as a disc drawn by disc_basis.
        u, _ = disc_basis(axes[k])
        assert np.allclose(pts[0], centers[k] + 0.02 * u)
    assert circle_segments(np.zeros((0, 3)), np.zeros((0, 3)), 0.01).shape == (0, 2, 3)
    with pytest.raises(ValueError, match="centres"):
        circle_segments(np.zeros((2, 3)), np.ones((3, 3)), 0.01)
