import math

import numpy as np
import pytest

from planner import PlannerConfig
from planner.stages.orientations import (
    entry_keys,
    lattice,
    offline_map,
    rotation,
    sample_orientations,
    yaw_symmetry,
)


def test_rotation_convention() -> None:
    rng = np.random.default_rng(1)
    phi, theta, gamma = (
        rng.uniform(0, 2 * np.pi, 20),
        rng.uniform(0, np.pi / 2, 20),
        rng.uniform(0, 6, 20),
    )
    r = rotation(phi, theta, gamma)
    assert np.allclose(r @ np.transpose(r, (0, 2, 1)), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1)
    axis = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    assert np.allclose(r[:, :, 2], axis)


def test_lattice_and_offline_map() -> None:
    lat = lattice(10.0, 60.0)
    assert lat.n_phi == 36 and lat.n_theta == 7
    assert lat.vectors.shape == (1 + 6 * 36, 3)
    m = offline_map(10.0, 15.0, 60.0)
    cos = lat.vectors @ lat.vectors.T
    assert np.all(cos[m] >= math.cos(math.radians(15)) - 1e-9)
    assert np.all(cos[~m] < math.cos(math.radians(15)))
    # Straight down: itself plus the ring at 10 degrees.
    assert m[0].sum() == 1 + 36
    assert offline_map(10.0, 15.0, 60.0) is m  # cached


def test_theta_bin_zero_collapses_phi() -> None:
    n = np.array([[0.0, 0.0, -1.0], [0.01, 0.0, -1.0], [0.0, -0.01, -1.0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keys, out = entry_keys(n, PlannerConfig())
    assert keys.tolist() == [0, 0, 0] and out == 0
    steep = np.array([[np.sin(np.radians(70)), 0.0, -np.cos(np.radians(70))]])
    keys, out = entry_keys(steep, PlannerConfig())
    assert keys.tolist() == [-1] and out == 1


def test_top_ten_percent_rule() -> None:
    """Only entries whose counts reach the 90th percentile of the unique keys' counts count."""
    lat = lattice(10.0, 60.0)
    # Entry 0 (straight) 1000 times, then 20 entries at theta = 40 deg seen 1, 2, ..., 20 times.
    normals = [np.array([0.0, 0.0, -1.0])] * 1000
    tilted = [1 + 36 * 3 + k for k in range(20)]
    for k, e in enumerate(tilted):
        normals += [-lat.vectors[e]] * (k + 1)
    cfg = PlannerConfig()
    o = sample_orientations(np.array(normals), np.array([[0.025, 0, 0], [-0.025, 0, 0]]), cfg)
    counts = np.array([1000, *range(1, 21)])
    kept = [0] + [
        e for e, c in zip(tilted, counts[1:], strict=True) if c >= np.percentile(counts, 90)
    ]
    assert o.n_keys == 21 and o.n_keys_kept == len(kept) == 3
    m = offline_map(10.0, 15.0, 60.0)
    assert set(np.unique(o.direction).tolist()) == set(np.flatnonzero(m[kept].any(0)).tolist())
    assert o.count == o.n_directions * 18  # 36 yaws, halved by the two-cup symmetry


@pytest.mark.parametrize(
    ("positions", "period"),
    [
        ([[0.025, 0, 0], [-0.025, 0, 0]], 18),
        ([[0.025, 0.025, 0], [-0.025, 0.025, 0], [-0.025, -0.025, 0], [0.025, -0.025, 0]], 9),
        ([[0.03, 0, 0], [-0.02, 0, 0]], 36),
    ],
)
def test_yaw_symmetry(positions: list[list[float]], period: int) -> None:
    assert yaw_symmetry(np.array(positions, float), 36) == period


def test_symmetric_yaws_can_be_kept() -> None:
    normals = np.tile([0.0, 0.0, -1.0], (10, 1))
    cups = np.array([[0.025, 0, 0], [-0.025, 0, 0]])
    o = sample_orientations(normals, cups, PlannerConfig(drop_symmetric_yaws=False))
    assert o.count == 37 * 36
    assert o.n_yaws == 36 and o.yaw_period == 36
