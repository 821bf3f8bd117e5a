"""Depth, labels and normals of triangle meshes seen by a pinhole camera (Open3D ray casting).

Pixel convention: pixel (row v, col u) has its centre at the integer coordinates (u, v), the
convention of :func:`planner.geometry.camera.backproject` (x = (u - cx) z / fx). The ray of pixel
(v, u) goes through K^-1 (u, v, 1), so a ray-cast surface back-projects onto itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np

Mesh = Any | tuple[np.ndarray, np.ndarray]
"""A legacy Open3D TriangleMesh or (vertices (V, 3) metres, faces (F, 3) int), camera frame."""


def mesh_arrays(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int32) of a legacy Open3D mesh or an array pair."""
    if isinstance(mesh, tuple):
        v, f = mesh
    else:
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32)


def tensor(a: np.ndarray) -> Any:
    """An Open3D tensor of a numpy array (its stubs do not know numpy arrays)."""
    import open3d as o3d

    make: Any = o3d.core.Tensor
    return make(np.ascontiguousarray(a))


def raycasting_scene(meshes: list[tuple[Mesh, int]]) -> tuple[Any, dict[int, int]]:
    """An Open3D RaycastingScene of the meshes and the label of each of its geometry ids."""
    import open3d as o3d

    rs: Any = o3d.t.geometry.RaycastingScene()
    label_of = {}
    for mesh, label in meshes:
        v, f = mesh_arrays(mesh)
        label_of[rs.add_triangles(tensor(v.astype(np.float32)), tensor(f.astype(np.uint32)))] = (
            label
        )
    return rs, label_of


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 6) rays from the camera centre through each pixel centre (u, v) integer, with
    direction K^-1 (u, v, 1) (its z component is 1, so the hit parameter is the depth)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    d = np.stack([u, v, np.ones_like(u)], axis=-1) @ Kinv.T
    return np.concatenate([np.zeros_like(d), d], axis=-1)


def cast(
    meshes: list[tuple[Mesh, int]], K: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast meshes given in the camera frame, each with an integer label.

    Returns depth (H, W) float64 metres along the optical axis (0 = nothing hit), labels
    (H, W) int32 (-1 = nothing) and normals (H, W, 3) unit, pointing towards the camera.
    """
    rs, label_of = raycasting_scene(meshes)
    r = pixel_rays(K, width, height)
    hit = rs.cast_rays(tensor(r.astype(np.float32)))
    t = hit["t_hit"].numpy().astype(np.float64)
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
