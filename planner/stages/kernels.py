"""Stage 4: encoded gripper kernels (paper 5.5, Algorithm 3).

A kernel for orientation R has half-size h = ceil(max |C0_i| / l) and shape (2h+1)^3; cup i
sits at kernel index round(R C0_i / l) + h. The sparse engine needs only those n offsets;
the dense engine fills a (2h+1)^3 array with the paper's decimal code 10^-(i+1).
"""

from __future__ import annotations

import math

import numpy as np

from planner.config import PlannerConfig
from planner.errors import GripperError
from planner.gripper import Gripper
from planner.stages.orientations import lattice, rotation

MAX_HALF_SIZE = 100_000
"""Kernel half-sizes beyond this (a 2 m gripper at 0.02 mm voxels) are refused."""


def half_size(gripper: Gripper, voxel_size: float) -> int:
    """h = ceil(max_i |C0_i| / l), at least 1 so that a single cup still has a kernel."""
    ratio = gripper.reach / voxel_size if voxel_size > 0 else math.inf
    if not math.isfinite(ratio) or ratio > MAX_HALF_SIZE:
        raise GripperError(
            f"gripper {gripper.name!r}: reach {gripper.reach:.4g} m at voxel_size "
            f"{voxel_size:.4g} m gives a kernel half-size of {ratio:.3g} cells, expected at most "
            f"{MAX_HALF_SIZE}; choose a larger voxel_size"
        )
    return max(1, math.ceil(ratio - 1e-9))


def kernel_offsets(
    rotations: np.ndarray, cup_positions: np.ndarray, voxel_size: float
) -> np.ndarray:
    """Cup cells relative to the TCP cell: (K, 3, 3), (n, 3) metres -> (K, n, 3) int64."""
    rotated = np.einsum("kab,nb->kna", rotations, cup_positions)
    return np.rint(rotated / voxel_size).astype(np.int64)


def check_encodable(gripper: Gripper, config: PlannerConfig) -> None:
    """Refuse a gripper whose cups share a kernel cell at some lattice orientation.

    Checked over the whole orientation lattice (every direction up to theta_max and every yaw),
    not only the sampled orientations, so that the answer does not depend on the scene.
    """
    if gripper.n_cups < config.min_cups:
        raise GripperError(
            f"gripper {gripper.name!r}: found {gripper.n_cups} cup(s), expected at least "
            f"min_cups = {config.min_cups}"
        )
    n = gripper.n_cups
    if n < 2:
        return
    pos = gripper.cup_positions
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    # Rounding moves each axis by at most l/2, so cups sqrt(3) l apart can never share a cell.
    if d[~np.eye(n, dtype=bool)].min() >= math.sqrt(3) * config.voxel_size:
        return
    lat = lattice(config.angle_step_deg, config.theta_max_deg)
    n_yaw = max(1, round(360.0 / config.angle_step_deg))
    gamma = np.tile(2 * np.pi * np.arange(n_yaw) / n_yaw, lat.phi.size)
    rots = rotation(np.repeat(lat.phi, n_yaw), np.repeat(lat.theta, n_yaw), gamma)
    # In chunks of orientations: the (K, n, n) comparison of a fine lattice is large.
    chunk = max(1, 2**22 // (n * n))
    hit = None
    for k0 in range(0, rots.shape[0], chunk):
        off = kernel_offsets(rots[k0 : k0 + chunk], pos, config.voxel_size)
        same = np.all(off[:, :, None, :] == off[:, None, :, :], axis=-1)
        same[:, np.arange(n), np.arange(n)] = False
        if same.any():
            k, i, j = np.argwhere(same)[0]
            hit = (k + k0, i, j)
            break
    if hit is not None:
        k, i, j = hit
        raise GripperError(
            f"gripper {gripper.name!r} at voxel_size {config.voxel_size * 1000:.3g} mm: cups {i} "
            f"and {j} ({d[i, j] * 1000:.1f} mm apart) fall in the same kernel cell at "
            f"orientation phi={math.degrees(np.repeat(lat.phi, n_yaw)[k]):.0f} deg, "
            f"theta={math.degrees(np.repeat(lat.theta, n_yaw)[k]):.0f} deg, "
            f"gamma={math.degrees(gamma[k]):.0f} deg, so the cup-ID code is ambiguous; "
            f"expected cups at least {math.sqrt(3) * config.voxel_size * 1000:.1f} mm apart or "
            "a smaller voxel_size"
        )


def decimal_kernels(offsets: np.ndarray, h: int, cups: slice) -> np.ndarray:
    """The paper's kernels for the cups in ``cups``: (K, n, 3) -> (K, 1, s, s, s) float32.

    Cup j of the slice is encoded as 10^-(j+1), so its activation is the (j+1)-th decimal.
    """
    k = offsets.shape[0]
    s = 2 * h + 1
    ker = np.zeros((k, 1, s, s, s), dtype=np.float32)
    sel = offsets[:, cups]
    kk = np.repeat(np.arange(k), sel.shape[1])
    jj = np.tile(np.arange(sel.shape[1]), k)
    idx = sel.reshape(-1, 3) + h
    ker[kk, 0, idx[:, 0], idx[:, 1], idx[:, 2]] = (10.0 ** -(jj + 1)).astype(np.float32)
    return ker
