"""Primitive objects on a floor, rendered by an overhead pinhole camera (Open3D ray casting).

Everything is given in the camera frame (x right, y down, z forward, metres): the floor is the
plane z = floor_depth and objects stand on it, towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from planner.scene import Scene


def _posed(mesh: Any, rotation: np.ndarray | None, center: tuple[float, float, float]) -> Any:
    """An Open3D ``mesh`` built around the origin, turned by ``rotation`` (3, 3) (None: not
    turned) and moved to ``center`` (3,) metres."""
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    mesh.rotate(R, center=np.zeros(3))
    mesh.translate(np.asarray(center, dtype=np.float64))
    return mesh


@dataclass(frozen=True)
class Box:
    """A cuboid: centre (3,) metres, size (3,) edge lengths metres, rotation (3, 3)."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: np.ndarray | None = field(default=None, compare=False)

    def mesh(self) -> Any:
        import open3d as o3d

        m = o3d.geometry.TriangleMesh.create_box(*self.size)
        m.translate(-np.asarray(self.size) / 2)
        return _posed(m, self.rotation, self.center)


@dataclass(frozen=True)
class Sphere:
    """A sphere: centre (3,) metres, radius metres."""

    center: tuple[float, float, float]
    radius: float

    def mesh(self) -> Any:
        import open3d as o3d

        m = o3d.geometry.TriangleMesh.create_sphere(self.radius, resolution=60)
        m.translate(np.asarray(self.center, dtype=np.float64))
        return m


@dataclass(frozen=True)
class Cylinder:
    """A cylinder: centre (3,), radius, height (metres), axis = rotation[:, 2]."""

    center: tuple[float, float, float]
    radius: float
    height: float
    rotation: np.ndarray | None = field(default=None, compare=False)

    def mesh(self) -> Any:
        import open3d as o3d

        m = o3d.geometry.TriangleMesh.create_cylinder(self.radius, self.height, resolution=60)
        return _posed(m, self.rotation, self.center)


Primitive = Box | Sphere | Cylinder


def intrinsics(width: int, height: int, fov_scale: float = 1.0) -> np.ndarray:
    """Intrinsics like the real Suction FCN camera (fx = 616.5 at 640 px), scaled to ``width``."""
    f = 616.52 * width / 640.0 * fov_scale
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def render(
    objects: list[Primitive],
    width: int = 640,
    height: int = 480,
    floor_depth: float = 0.8,
    K: np.ndarray | None = None,
    affordance: str = "truth",
    cup_radius: float = 0.01,
    name: str = "constructed",
) -> Scene:
    """Ray-cast the objects and the floor into a :class:`Scene`.

    ``affordance``: "truth" (on object surfaces, the cosine between the true normal and the
    viewing axis, zero within half a cup radius of an object's silhouette edge; the floor is 0)
    or "analytic" (the depth-only estimate, restricted to object pixels as background
    subtraction would). Ground truth in ``scene.truth``: ``object_id`` (H, W) int32 (0 = floor,
    -1 = nothing), ``normals`` (H, W, 3) true unit normals towards the camera, ``depth`` (H, W)
    and the true meshes (keys of :mod:`planner.sim.truth_meshes`, the floor as the tote).
    """
    import open3d as o3d

    from planner.sim.raycast import cast, mesh_arrays
    from planner.sim.truth_meshes import outward_faces, pack_meshes

    k = intrinsics(width, height) if K is None else np.asarray(K, dtype=np.float64)
    floor = o3d.geometry.TriangleMesh.create_box(20.0, 20.0, 0.01)
    floor.translate(np.array([-10.0, -10.0, floor_depth]))
    floor_v, floor_f = mesh_arrays(floor)
    arrays = [mesh_arrays(obj.mesh()) for obj in objects]
    arrays = [(v, outward_faces(v, f)) for v, f in arrays]
    meshes = [((floor_v, floor_f), 0)] + [(m, i + 1) for i, m in enumerate(arrays)]
    depth, obj_id, normals = cast(meshes, k, width, height)
    on_obj = obj_id > 0
    if affordance == "analytic":
        from planner.affordance.analytic import analytic_affordance

        aff = analytic_affordance(depth, k, cup_radius=cup_radius, mask=on_obj)
    else:
        facing = np.clip(-normals[..., 2], 0.0, 1.0)
        edge = np.zeros_like(on_obj)
        edge[:, 1:] |= obj_id[:, 1:] != obj_id[:, :-1]
        edge[:, :-1] |= obj_id[:, 1:] != obj_id[:, :-1]
        edge[1:, :] |= obj_id[1:, :] != obj_id[:-1, :]
        edge[:-1, :] |= obj_id[1:, :] != obj_id[:-1, :]
        dist_px = ndimage.distance_transform_edt(~edge)
        dist_m = dist_px * np.where(depth > 0, depth, floor_depth) / k[0, 0]
        aff = np.where(on_obj & (dist_m >= 0.5 * cup_radius), facing, 0.0)
    return Scene.from_arrays(
        depth.astype(np.float32),
        k,
        aff.astype(np.float32),
        name=name,
        truth={
            "object_id": obj_id,
            "normals": normals.astype(np.float32),
            "depth": depth.astype(np.float32),
            # The true meshes (camera frame = world frame here), for the seal judge.
            **pack_meshes(arrays),
            "poses": np.tile(np.eye(4), (len(objects), 1, 1)),
            "present": np.ones(len(objects), dtype=bool),
            "tote_vertices": floor_v,
            "tote_faces": floor_f,
            "camera_pose": np.eye(4),
        },
    )
