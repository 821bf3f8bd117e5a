"""The wrench score of generated scenes: whether a single suction cup at a pixel can hold the
object against the torque of its own weight, as SuctionNet-1Billion scores it.

SuctionNet-1Billion labels a suction as seal score x wrench score. The wrench score models the
cup as able to resist a bending moment up to ``k * r * pi * sqrt(2)`` (k = 15.6, the cup's
stiffness constant there; r the cup radius) per unit of the object's mass. Gravity pulls at the
object's centre of mass; its moment about the contact point, less the part about the cup's own
axis (which the seal does not resist by peeling), must stay below that:

    score = 1 - min(1, |tau_perp| / tau_max),  tau = (c - p) x g,  |g| = 9.8 m/s^2

with ``c`` the centre of mass, ``p`` the contact point and the cup's axis along the surface
normal. A contact right above the centre of mass scores 1; with the cup vertical, one 7 cm
(10 mm cup) or more to the side scores 0. The seal map alone (:mod:`planner.sim.lip_seal`)
scores every flat patch alike, the rim of a box as its middle; the product is the suction
score SuctionNet-1Billion trains and evaluates on.
"""

from __future__ import annotations

import math

import numpy as np

from planner.compute.short_axes import lengths
from planner.geometry.camera import backproject
from planner.sim.truth_meshes import mesh_centroid, unpack_meshes

STIFFNESS = 15.6
"""SuctionNet-1Billion's k of the wrench threshold (N/m per kg, with the radius in metres)."""
GRAVITY = 9.8
"""m/s^2."""


def wrench_threshold(cup_radius: float) -> float:
    """The largest bending moment per kg of object, N m / kg: k r pi sqrt(2)."""
    return STIFFNESS * cup_radius * math.pi * math.sqrt(2.0)


def wrench_map(
    depth: np.ndarray,
    K: np.ndarray,
    normals: np.ndarray,
    object_id: np.ndarray,
    centres: np.ndarray,
    gravity: np.ndarray,
    cup_radius: float,
) -> np.ndarray:
    """(H, W) float32 wrench score in [0, 1] of a cup at each object pixel, 0 elsewhere.

    ``depth`` (H, W) true metres; ``normals`` (H, W, 3) true unit normals towards the camera;
    ``object_id`` (H, W) labels (k + 1 for object k, 0 the tote, -1 nothing); ``centres``
    (n, 3) each object's centre of mass, camera frame, metres; ``gravity`` (3,) the unit
    direction of gravity in the camera frame.
    """
    h, w = depth.shape
    out = np.zeros((h, w), dtype=np.float32)
    on = (object_id > 0) & (depth > 0) & (object_id <= len(centres))
    if not on.any():
        return out
    rows, cols = np.nonzero(on)
    p = backproject(rows.astype(np.float64), cols.astype(np.float64), depth[on], K)
    c = np.asarray(centres, dtype=np.float64)[object_id[on] - 1]
    g = GRAVITY * np.asarray(gravity, dtype=np.float64) / np.linalg.norm(gravity)
    tau = np.cross(c - p, g)
    axis = np.asarray(normals, dtype=np.float64)[on]
    length = lengths(axis)
    known = length > 0.5  # pixels without a normal score 0
    axis = np.where(known[:, None], axis / np.maximum(length, 1e-12)[:, None], 0.0)
    tau_perp = tau - np.einsum("ij,ij->i", tau, axis)[:, None] * axis
    score = 1.0 - np.minimum(1.0, lengths(tau_perp) / wrench_threshold(cup_radius))
    out[rows, cols] = np.where(known, score, 0.0)
    return out


def scene_wrench_map(
    truth: dict[str, np.ndarray], K: np.ndarray, cup_radius: float = 0.01
) -> np.ndarray:
    """:func:`wrench_map` of a generated scene from its truth (true depth, normals, object ids,
    object meshes and poses, camera pose)."""
    T_cw = np.linalg.inv(np.asarray(truth["camera_pose"], dtype=np.float64))
    poses = np.asarray(truth["poses"], dtype=np.float64)
    centres = []
    for k, (v, f) in enumerate(unpack_meshes(truth)):
        local = mesh_centroid(v, f)
        centres.append((T_cw @ poses[k] @ np.append(local, 1.0))[:3])
    gravity = T_cw[:3, :3] @ np.array([0.0, 0.0, -1.0])
    return wrench_map(
        np.asarray(truth["depth"], dtype=np.float64),
        K,
        np.asarray(truth["normals"], dtype=np.float64),
        np.asarray(truth["object_id"]),
        np.asarray(centres).reshape(-1, 3),
        gravity,
        cup_radius,
    )
