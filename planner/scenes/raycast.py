"""Depth, labels and normals of triangle meshes seen by a pinhole camera (Open3D ray casting)."""

from __future__ import annotations

from typing import Any

import numpy as np


def cast(
    meshes: list[tuple[Any, int]], K: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast legacy Open3D meshes given in the camera frame, each with an integer label.

    Returns depth (H, W) float64 metres along the optical axis (0 = nothing hit), labels
    (H, W) int32 (-1 = nothing) and normals (H, W, 3) unit, pointing towards the camera.
    """
    import open3d as o3d

    rs = o3d.t.geometry.RaycastingScene()
    label_of = {}
    for mesh, label in meshes:
        label_of[rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))] = label
    tensor: Any = o3d.core.Tensor  # its stubs do not know numpy arrays
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        intrinsic_matrix=tensor(np.asarray(K, dtype=np.float64)),
        extrinsic_matrix=tensor(np.eye(4)),
        width_px=width,
        height_px=height,
    )
    hit = rs.cast_rays(rays)
    r = rays.numpy()
    t = hit["t_hit"].numpy()
    geom = hit["geometry_ids"].numpy().astype(np.int64)
    normals = hit["primitive_normals"].numpy().astype(np.float64)
    finite = np.isfinite(t)
    depth = np.where(finite, r[..., 2] + t * r[..., 5], 0.0)
    labels = np.full((height, width), -1, dtype=np.int32)
    for gid, label in label_of.items():
        labels[finite & (geom == gid)] = label
    normals *= np.where(np.einsum("hwc,hwc->hw", normals, r[..., 3:]) > 0, -1.0, 1.0)[..., None]
    normals[~finite] = 0.0
    return depth, labels, normals
