"""Packing the true triangle meshes of a generated scene into ``scene.truth`` arrays, and back.

:class:`planner.scene.Scene` saves each ``truth`` entry as one array, so the meshes of all
objects travel concatenated with offsets (keys below, all in SI units):

* ``mesh_vertices`` (V, 3) float64, metres, each object's vertices in its own object frame,
  objects one after the other; ``mesh_vertex_offsets`` (N + 1,) int64: object k's vertices are
  rows ``[off[k], off[k + 1])``.
* ``mesh_faces`` (F, 3) int32, vertex indices local to the object's own block;
  ``mesh_face_offsets`` (N + 1,) int64 likewise.
* ``poses`` (N, 4, 4) float64, T_world_object of each object; ``present`` (N,) bool, whether
  it is in the scene (removed objects are parked far away).
* ``tote_vertices`` (V, 3) float64 and ``tote_faces`` (F, 3) int32: the tote (floor and
  walls), world frame, label 0.
* ``camera_pose`` (4, 4) float64, T_world_camera.

Object k has label k + 1 in ``object_id`` maps and in the judge.
"""

from __future__ import annotations

import numpy as np

from planner.errors import InputFileError

MESH_KEYS = (
    "mesh_vertices",
    "mesh_vertex_offsets",
    "mesh_faces",
    "mesh_face_offsets",
    "poses",
    "tote_vertices",
    "tote_faces",
    "camera_pose",
)


def _tetrahedra(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each face's corners a, b, c (F, 3) and six times the signed volume (F,) of the
    tetrahedron it spans with the origin."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return a, b, c, np.einsum("ij,ij->i", a, np.cross(b, c))


def outward_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) faces of a closed, consistently wound mesh turned so that its signed volume is
    positive (normals outwards): a ray that meets a face from behind started inside."""
    vol = float(_tetrahedra(vertices, faces)[3].sum())
    return faces[:, ::-1].copy() if vol < 0 else faces


def mesh_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centre of mass (3,) metres of the solid a closed, outward-wound mesh bounds, uniform
    density (signed tetrahedra from the origin); the vertices' mean for a degenerate one."""
    v = np.asarray(vertices, dtype=np.float64)
    if len(faces) == 0:
        return v.mean(axis=0) if len(v) else np.zeros(3)
    a, b, c, vol = _tetrahedra(v, np.asarray(faces))
    total = vol.sum()
    if abs(total) < 1e-15:
        return v.mean(axis=0)
    return (vol[:, None] * (a + b + c)).sum(axis=0) / (4.0 * total)


def pack_meshes(meshes: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """``mesh_*`` arrays of a list of (vertices (V, 3), faces (F, 3)) in object frames."""
    vs = [np.asarray(v, dtype=np.float64).reshape(-1, 3) for v, _ in meshes]
    fs = [np.asarray(f, dtype=np.int32).reshape(-1, 3) for _, f in meshes]
    return {
        "mesh_vertices": np.concatenate(vs) if vs else np.zeros((0, 3)),
        "mesh_vertex_offsets": np.cumsum([0] + [len(v) for v in vs]).astype(np.int64),
        "mesh_faces": np.concatenate(fs) if fs else np.zeros((0, 3), np.int32),
        "mesh_face_offsets": np.cumsum([0] + [len(f) for f in fs]).astype(np.int64),
    }


def unpack_meshes(truth: dict[str, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each object's (vertices (V, 3) float64 object frame, faces (F, 3) int32)."""
    v, vo = np.asarray(truth["mesh_vertices"]), np.asarray(truth["mesh_vertex_offsets"])
    f, fo = np.asarray(truth["mesh_faces"]), np.asarray(truth["mesh_face_offsets"])
    return [
        (v[vo[k] : vo[k + 1]].astype(np.float64), f[fo[k] : fo[k + 1]].astype(np.int32))
        for k in range(len(vo) - 1)
    ]


def has_meshes(truth: dict[str, np.ndarray]) -> bool:
    """Whether ``truth`` carries everything :func:`camera_frame_meshes` needs."""
    return all(k in truth for k in MESH_KEYS)


def camera_frame_meshes(
    truth: dict[str, np.ndarray],
) -> list[tuple[tuple[np.ndarray, np.ndarray], int]]:
    """The scene's true surfaces in the camera frame, ((vertices, faces), label) per mesh:
    the tote (label 0) and every present object k (label k + 1)."""
    if not has_meshes(truth):
        missing = [k for k in MESH_KEYS if k not in truth]
        raise InputFileError(
            f"scene truth: missing {missing}, expected the true meshes of a generated scene "
            "(regenerate it with 'multicup scenes generate')"
        )
    T_cw = np.linalg.inv(np.asarray(truth["camera_pose"], dtype=np.float64))
    poses = np.asarray(truth["poses"], dtype=np.float64)
    objects = unpack_meshes(truth)
    present = np.asarray(truth.get("present", np.ones(len(objects), bool)), dtype=bool)

    def moved(v: np.ndarray, T: np.ndarray) -> np.ndarray:
        return v @ T[:3, :3].T + T[:3, 3]

    out = [
        (
            (
                moved(np.asarray(truth["tote_vertices"], dtype=np.float64), T_cw),
                np.asarray(truth["tote_faces"], np.int32),
            ),
            0,
        )
    ]
    for k, (v, f) in enumerate(objects):
        if present[k] and len(f):
            out.append(((moved(v, T_cw @ poses[k]), f), k + 1))
    return out
