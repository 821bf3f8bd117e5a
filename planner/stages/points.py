"""Stage 1: affordable points and their surface normals (camera frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner._moved import moved_names
from planner.config import PlannerConfig
from planner.geometry.camera import normals_at, open3d_normals
from planner.scene import Scene


@dataclass(frozen=True)
class AffordablePoints:
    """Points of the affordable pixels.

    Attributes:
        points: (N, 3) float64, metres, camera frame.
        normals: (N, 3) float64 unit normals towards the camera (zero rows: unknown normal).
        pixels: (N, 2) int64 (row, col) of each point.
        affordance: (N,) float32 affordance of each point.
        mask: (H, W) bool, the affordable pixels.
    """

    points: np.ndarray
    normals: np.ndarray
    pixels: np.ndarray
    affordance: np.ndarray
    mask: np.ndarray

    @property
    def count(self) -> int:
        return int(self.points.shape[0])


def affordable_points(scene: Scene, config: PlannerConfig) -> AffordablePoints:
    """Stage 1: pixels with a reading and affordance above the threshold, back-projected."""
    valid = scene.depth > 0
    mask = valid & (scene.affordance > config.affordance_threshold)
    # The depth and affordance at the pixels by their flat indices (0.18 against 0.75 ms
    # for 100k pixels by rows and columns).
    flat = np.flatnonzero(mask)
    from planner.geometry.camera_loops import pixel_points

    pts, pixels = pixel_points(
        flat, np.ascontiguousarray(scene.depth), np.asarray(scene.K, dtype=np.float64)
    )
    rows, cols = np.ascontiguousarray(pixels[:, 0]), np.ascontiguousarray(pixels[:, 1])
    if config.normals == "open3d":
        normals = open3d_normals(pts, config.open3d_knn) if len(pts) >= 3 else np.zeros_like(pts)
    else:
        normals = normals_at(scene.depth, scene.K, rows, cols, config.normal_smoothing_px)
    return AffordablePoints(
        points=pts,
        normals=normals,
        pixels=pixels,
        affordance=np.take(scene.affordance, flat),
        mask=mask,
    )


# The names this module held before the split, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
