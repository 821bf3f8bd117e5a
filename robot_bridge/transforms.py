"""Small rigid-transform helpers (4x4 homogeneous matrices, metres, radians)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(3, 3), (3,) -> (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def from_rpy_deg(translation: list[float], rpy_deg: list[float]) -> np.ndarray:
    """Translation and roll-pitch-yaw (degrees, fixed XYZ axes) -> (4, 4)."""
    r = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    return make_T(r, np.asarray(translation, dtype=np.float64))


def inverse(T: np.ndarray) -> np.ndarray:
    r = T[:3, :3]
    return make_T(r.T, -r.T @ T[:3, 3])


def quaternion_xyzw(rotation: np.ndarray) -> list[float]:
    return [float(v) for v in Rotation.from_matrix(rotation).as_quat()]
