"""The contact stage's orders: each object set's turn among the candidates (against the numpy
statement of it) and the single-cup fallback's goals."""

from __future__ import annotations

import numpy as np

from planner.contact.order import interleaved_order
from planner.single_cup.goals import fallback_goals


def test_interleaved_order_gives_each_object_set_a_turn() -> None:
    labels = np.array([[4, 5], [4, 5], [4, 5], [1, 1], [4, 5], [2, 2]])
    active = np.ones_like(labels, bool)
    order, sets, within = interleaved_order(labels, active, 8)
    assert order.tolist() == [0, 3, 5, 1, 2, 4, 6, 7]
    assert sets[[0, 1, 2, 4]].tolist() == [sets[0]] * 4 and len(set(sets[[0, 3, 5]])) == 3
    assert sets[6:].tolist() == [-1, -1] and within.tolist() == [0, 1, 2, 0, 3, 0, 6, 7]


def _interleaved_numpy(
    labels: np.ndarray, active: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numpy statement of the interleaved order that the compiled turns replaced."""
    h = labels.shape[0]
    bits = np.where(active, np.left_shift(1, np.mod(labels, 63)), 0).astype(np.int64)
    key = np.bitwise_or.reduce(bits, axis=1)
    _, group = np.unique(key, return_inverse=True)
    group = group.reshape(-1)
    order = np.argsort(group, kind="stable")
    start = np.r_[0, np.flatnonzero(np.diff(group[order])) + 1]
    within = np.empty(h, np.int64)
    within[order] = np.arange(h) - np.repeat(start, np.diff(np.r_[start, h]))
    head = np.lexsort((np.arange(h), within)).astype(np.int64)
    sets = np.concatenate([group.astype(np.int64), np.full(horizon - h, -1, np.int64)])
    rest = np.arange(h, horizon, dtype=np.int64)
    return np.concatenate([head, rest]), sets, np.concatenate([within, rest])


def test_interleaved_order_is_the_numpy_statement_of_it() -> None:
    """Random labels (negative ones and ones of 63 and beyond too, which share bits), random
    active cups, 1 to 16 cups: the same order, sets and ranks as numpy's unique and sorts."""
    rng = np.random.default_rng(8)
    for _ in range(60):
        h, n = int(rng.integers(1, 300)), int(rng.integers(1, 17))
        labels = rng.integers(-3, int(rng.choice([4, 40, 200])), size=(h, n)).astype(np.int64)
        active = rng.random((h, n)) < 0.7
        horizon = h + int(rng.integers(0, 20))
        got = interleaved_order(labels, active, horizon)
        for a, b in zip(got, _interleaved_numpy(labels, active, horizon), strict=True):
            assert a.dtype == b.dtype and np.array_equal(a, b)


def test_fallback_goals_best_first_and_spread() -> None:
    pts = np.array([[0, 0, 0.5], [0.001, 0, 0.5], [0.05, 0, 0.5], [0.1, 0, 0.5]])
    normals = np.tile([0.0, 0.0, -1.0], (4, 1))
    normals[3] = 0.0  # no normal: never a goal
    aff = np.array([0.9, 0.95, 0.7, 1.0])
    assert fallback_goals(pts, normals, aff, 0.01, 10).tolist() == [1, 2]
