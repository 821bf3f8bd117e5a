"""Shapes and colours the 3D layers are drawn with: pure numpy (and trimesh for meshes), no
viser, so that each can be checked on its own."""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from planner.compute.short_axes import column_bounds

AFFORDANCE_STOPS = np.array([[30, 40, 110], [40, 170, 220], [250, 220, 60], [220, 40, 30]], float)
SEAL_STOPS = np.array([[220, 40, 30], [245, 200, 40], [40, 200, 90]], float)


def wxyz(rotation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) quaternion w, x, y, z (viser's convention)."""
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return np.array([w, x, y, z])


def ramp(values: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """(N,) values in [0, 1] -> (N, 3) uint8, linear between the (k, 3) colour ``stops``
    spaced evenly over [0, 1] (values outside are clipped)."""
    t = np.clip(np.asarray(values, float), 0, 1) * (len(stops) - 1)
    i = np.minimum(t.astype(int), len(stops) - 2)
    f = (t - i)[:, None]
    return ((1 - f) * stops[i] + f * stops[i + 1]).astype(np.uint8)


def most_cups_per_cell(cells: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct cells of (C, 3) int kernel-hit cells (any integers: the padded TCP domain
    reaches outside the grid), each with the most cups of its hits ((C,) ints >= 0): (U, 3)
    cells and (U,) counts, in the cells' x-major order.

    A bin's hits stand on few cells (98k hits of the `make run` bin on 1.8k cells, one per
    orientation that lands there): drawn once each, the layer shows the same cells, each in
    the colour of its strongest hit rather than of whichever orientation was drawn last."""
    if len(cells) == 0:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    lo, hi = column_bounds(cells)
    span = hi - lo + 1
    # Column by column (planner/compute/short_axes.py): the (C, 3) broadcasts took 6x as long.
    key = ((cells[:, 0] - lo[0]) * span[1] + (cells[:, 1] - lo[1])) * span[2] + (
        cells[:, 2] - lo[2]
    )
    size = int(span.prod())
    if size > 8 * len(key) + (1 << 20):
        # Hits spread over a large box (a sparse grid): sort instead of a dense table.
        uniq, inverse = np.unique(key, return_inverse=True)
        top = np.zeros(len(uniq), np.int64)
        np.maximum.at(top, inverse, counts)
        return _unflatten(uniq, lo, span), top
    best = np.zeros(size, np.int64)
    # One pass per count present, lowest first: a cell keeps the last, highest, count written
    # (every write of a pass writes the same value, so repeated cells are no question).
    present = np.flatnonzero(np.bincount(counts))
    for c in present:
        best[key[counts == c]] = c + 1  # +1: a count of 0 still marks its cell
    flat = np.flatnonzero(best)
    return _unflatten(flat, lo, span), best[flat] - 1


def _unflatten(flat: np.ndarray, lo: np.ndarray, span: np.ndarray) -> np.ndarray:
    """(U,) x-major indices over a box of ``span`` cells from ``lo`` -> (U, 3) cells."""
    x, rest = np.divmod(flat, span[1] * span[2])
    y, z = np.divmod(rest, span[2])
    return np.stack([x + lo[0], y + lo[1], z + lo[2]], axis=1)


def affordance_colors(a: np.ndarray) -> np.ndarray:
    """Affordance in [0, 1] -> (N, 3) uint8: dark blue (0) through cyan and yellow to red (1)."""
    return ramp(a, AFFORDANCE_STOPS)


def seal_colors(seal: np.ndarray) -> np.ndarray:
    """Seal estimate in [0, 1] -> (N, 3) uint8: red (0) through yellow (0.5, the threshold) to
    green (1)."""
    return ramp(seal, SEAL_STOPS)


def disc_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit (3,) vectors that span the plane normal to ``axis`` (any length)."""
    a = axis / np.linalg.norm(axis)
    u = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def disc_mesh(
    center: np.ndarray, axis: np.ndarray, radius: float, n: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """A filled disc, (n + 1, 3) float32 vertices and (n, 3) uint32 faces (double-sided use)."""
    u, v = disc_basis(axis)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rim = center + radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
    verts = np.concatenate([center[None], rim]).astype(np.float32)
    k = np.arange(n)
    faces = np.stack([np.zeros(n, int), 1 + k, 1 + (k + 1) % n], axis=1).astype(np.uint32)
    return verts, faces


def circle_segments(
    centers: np.ndarray, normals: np.ndarray, radius: float, n: int = 20
) -> np.ndarray:
    """Cup rims: (k, 3) centres and (k, 3) axes (any length) -> (k * n, 2, 3) line segments,
    rim by rim. All rims at once: one disc basis per rim in a loop took 3 ms for the 40 rims
    of 20 two-cup candidates (320 with 16 cups)."""
    centers = np.asarray(centers, float).reshape(-1, 3)
    axes = np.asarray(normals, float).reshape(-1, 3)
    if len(centers) != len(axes):
        raise ValueError(f"circle_segments: {len(centers)} centres, {len(axes)} axes")
    a = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    # The same basis as disc_basis: x unless the axis is near it, then y.
    ref = np.zeros_like(a)
    near_x = np.abs(a[:, 0]) >= 0.9
    ref[~near_x, 0] = 1.0
    ref[near_x, 1] = 1.0
    u = np.cross(a, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(a, u)
    ang = np.linspace(0, 2 * np.pi, n + 1)
    pts = centers[:, None] + radius * (
        np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * v[:, None]
    )
    return np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)


@cache
def unit_box() -> tuple[np.ndarray, np.ndarray]:
    """A unit cube around the origin: (8, 3) float32 vertices, (12, 3) uint32 faces (wound
    outwards), Open3D's box moved to the origin. Built once (every plan draws its voxels
    with it); the arrays are read-only."""
    import open3d as o3d

    box = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
    v = (np.asarray(box.vertices) - 0.5).astype(np.float32)
    return _frozen(v), _frozen(np.asarray(box.triangles).astype(np.uint32))


@cache
def icosphere() -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere, one subdivision: float32 vertices and uint32 faces. Built once (trimesh
    took 0.8 ms a plan for the candidates' markers); the arrays are read-only."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1)
    return _frozen(s.vertices.astype(np.float32)), _frozen(s.faces.astype(np.uint32))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def geometry_mesh(go: Any) -> Any:
    """A trimesh for a Pinocchio geometry object: its mesh file, or its coal primitive (None
    for a kind not drawn)."""
    import trimesh

    if Path(go.meshPath).is_file():
        return trimesh.load(go.meshPath, force="mesh")
    geom = go.geometry
    kind = type(geom).__name__
    if kind == "Box":
        return trimesh.creation.box(extents=2 * np.asarray(geom.halfSide))
    if kind == "Cylinder":
        return trimesh.creation.cylinder(radius=geom.radius, height=2 * geom.halfLength)
    if kind == "Sphere":
        return trimesh.creation.icosphere(radius=geom.radius)
    return None
