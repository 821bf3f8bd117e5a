"""Stage 3: gripper orientation samples from the point normals (paper 5.4, Algorithm 2).

A gripper orientation is R = Rz(phi) Ry(theta) Rz(gamma); R[:, 2], the approach axis, is
(sin t cos p, sin t sin p, cos t). A surface with normal n (towards the camera) is best
approached along -n, so normal entries are keyed on the direction -n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from planner.compute.bucket_order import bucket_counts
from planner.compute.short_axes import lengths
from planner.compute.threads import run_all
from planner.config import PlannerConfig


def rotation(phi: np.ndarray, theta: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """R = Rz(phi) Ry(theta) Rz(gamma) for (K,) radians -> (K, 3, 3)."""
    phi, theta, gamma = (np.asarray(a, dtype=np.float64) for a in (phi, theta, gamma))
    cp, sp = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    r = np.empty((*phi.shape, 3, 3))
    r[..., 0, 0] = cp * ct * cg - sp * sg
    r[..., 0, 1] = -cp * ct * sg - sp * cg
    r[..., 0, 2] = cp * st
    r[..., 1, 0] = sp * ct * cg + cp * sg
    r[..., 1, 1] = -sp * ct * sg + cp * cg
    r[..., 1, 2] = sp * st
    r[..., 2, 0] = -st * cg
    r[..., 2, 1] = st * sg
    r[..., 2, 2] = ct
    return r


def direction_angles(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth phi in [0, 2pi) and polar angle theta in [0, pi] of (N, 3) unit vectors."""

    def phi() -> np.ndarray:
        return np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)

    def theta() -> np.ndarray:
        return np.arccos(np.clip(v[:, 2], -1.0, 1.0))

    if len(v) < PARALLEL_MIN_VECTORS:
        return phi(), theta()
    # numpy's trigonometry releases the GIL: the two angles at once (1.5 ms each at 47k).
    p, t = run_all(phi, theta)
    return p, t


PARALLEL_MIN_VECTORS = 8192
"""Fewest vectors whose two angles :func:`direction_angles` computes in two threads."""


@dataclass(frozen=True)
class Lattice:
    """The delta-alpha lattice of directions with theta in [0, theta_max].

    Attributes:
        n_phi: azimuth bins over [0, 2pi).
        n_theta: polar bins 0 .. n_theta - 1 (bin 0 is the single direction +z).
        step: radians between polar bins; the azimuth step is 2pi / n_phi.
        phi, theta: (D,) radians of each lattice direction, D = 1 + (n_theta - 1) * n_phi.
        vectors: (D, 3) unit vectors.
    """

    n_phi: int
    n_theta: int
    step: float
    phi: np.ndarray
    theta: np.ndarray
    vectors: np.ndarray

    def index(self, phi_bin: np.ndarray, theta_bin: np.ndarray) -> np.ndarray:
        """Lattice index of (phi_bin, theta_bin); theta bin 0 collapses to index 0."""
        return np.where(theta_bin == 0, 0, 1 + (theta_bin - 1) * self.n_phi + phi_bin)


@lru_cache(maxsize=16)
def lattice(step_deg: float, theta_max_deg: float) -> Lattice:
    step = math.radians(step_deg)
    n_phi = max(1, round(360.0 / step_deg))
    n_theta = math.floor(theta_max_deg / step_deg + 1e-9) + 1
    phi = [0.0]
    theta = [0.0]
    for t in range(1, n_theta):
        for p in range(n_phi):
            phi.append(2 * math.pi * p / n_phi)
            theta.append(t * step)
    ph, th = np.array(phi), np.array(theta)
    vec = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
    for a in (ph, th, vec):
        a.setflags(write=False)
    return Lattice(n_phi, n_theta, step, ph, th, vec)


@lru_cache(maxsize=16)
def offline_map(step_deg: float, tol_deg: float, theta_max_deg: float) -> np.ndarray:
    """The offline map M as a (D, D) bool matrix: M[e, g] is true when lattice direction g is
    within ``tol_deg`` of the ideal approach direction of normal entry e. Built once, cached."""
    lat = lattice(step_deg, theta_max_deg)
    cos = lat.vectors @ lat.vectors.T
    m = cos >= math.cos(math.radians(tol_deg)) - 1e-12
    m.setflags(write=False)
    return m


def yaw_symmetry(cup_positions: np.ndarray, n_yaw: int, tol: float = 1e-6) -> int:
    """Smallest k >= 1 such that a yaw of 2pi k / n_yaw maps the cup layout onto itself.

    Returns n_yaw when only the full turn does. Yaws j and j + k then give the same cup
    positions with cup IDs permuted: the same physical grasp.
    """
    xy = cup_positions[:, :2]
    for k in range(1, n_yaw):
        a = 2 * math.pi * k / n_yaw
        if n_yaw % k:
            continue
        c, s = math.cos(a), math.sin(a)
        rot = xy @ np.array([[c, s], [-s, c]])
        d = np.linalg.norm(rot[:, None, :] - xy[None, :, :], axis=-1)
        if np.all(d.min(axis=1) < tol) and np.all(d.min(axis=0) < tol):
            return k
    return n_yaw


def _yaw_period(cup_positions: np.ndarray, n_yaw: int) -> int:
    """:func:`yaw_symmetry`, remembered per layout (a gripper is planned with again and again)."""
    c = np.ascontiguousarray(cup_positions, dtype=np.float64)
    return _yaw_period_of(c.tobytes(), c.shape[0], n_yaw)


@lru_cache(maxsize=64)
def _yaw_period_of(layout: bytes, n_cups: int, n_yaw: int) -> int:
    return yaw_symmetry(np.frombuffer(layout, dtype=np.float64).reshape(n_cups, 3), n_yaw)


@dataclass(frozen=True)
class Orientations:
    """Sampled gripper orientations.

    Attributes:
        rotations: (K, 3, 3) float64, R = Rz(phi) Ry(theta) Rz(gamma), camera frame.
        phi, theta, gamma: (K,) radians.
        direction: (K,) lattice index of each orientation's approach direction.
        n_keys: unique normal entry keys among the points (within theta_max).
        n_keys_kept: entries kept by the top-percentile rule.
        n_directions: lattice approach directions in the union of the kept entries.
        n_yaws: yaw lattice steps in a full turn.
        yaw_period: yaws sampled per direction: the steps after which the cup layout
            repeats (n_yaws when symmetric yaws are kept).
        n_points_out_of_range: points whose ideal approach is steeper than theta_max.
    """

    rotations: np.ndarray
    phi: np.ndarray
    theta: np.ndarray
    gamma: np.ndarray
    direction: np.ndarray
    n_keys: int
    n_keys_kept: int
    n_directions: int
    n_yaws: int
    yaw_period: int
    n_points_out_of_range: int

    @property
    def count(self) -> int:
        return int(self.rotations.shape[0])


def entry_keys(normals: np.ndarray, config: PlannerConfig) -> tuple[np.ndarray, int]:
    """Lattice index of each point's normal entry; -1 for unknown or too steep normals.

    Returns (keys (N,) int64, count of points out of range).
    """
    lat = lattice(config.angle_step_deg, config.theta_max_deg)
    known = lengths(normals) > 0.5
    phi, theta = direction_angles(-normals)
    theta_bin = np.rint(theta / lat.step).astype(np.int64)
    phi_bin = np.mod(np.rint(phi / (2 * np.pi / lat.n_phi)).astype(np.int64), lat.n_phi)
    in_range = known & (theta_bin < lat.n_theta)
    keys = np.where(in_range, lat.index(phi_bin, np.minimum(theta_bin, lat.n_theta - 1)), -1)
    return keys, int(np.count_nonzero(known & ~in_range))


def sample_orientations(
    normals: np.ndarray, cup_positions: np.ndarray, config: PlannerConfig
) -> Orientations:
    """Algorithm 2: normal entries with top counts -> lattice directions -> x yaws."""
    lat = lattice(config.angle_step_deg, config.theta_max_deg)
    keys, n_out = entry_keys(normals, config)
    keys = keys[keys >= 0]
    n_yaw = max(1, round(360.0 / config.angle_step_deg))
    period = _yaw_period(cup_positions, n_yaw) if config.drop_symmetric_yaws else n_yaw
    if keys.size == 0:
        empty = np.zeros(0)
        return Orientations(
            np.zeros((0, 3, 3)),
            empty,
            empty,
            empty,
            np.zeros(0, np.int64),
            0,
            0,
            0,
            n_yaw,
            period,
            n_out,
        )
    # np.unique's sorted keys and counts, by counting over the lattice's directions.
    uniq, counts = bucket_counts(keys, lat.vectors.shape[0])
    threshold = np.percentile(counts, config.key_percentile)
    kept = uniq[counts >= threshold]
    m = offline_map(config.angle_step_deg, config.normal_tol_deg, config.theta_max_deg)
    dirs = np.flatnonzero(m[kept].any(axis=0))
    yaws = 2 * np.pi * np.arange(period) / n_yaw
    d_idx = np.repeat(dirs, period)
    gamma = np.tile(yaws, dirs.size)
    phi = lat.phi[d_idx]
    theta = lat.theta[d_idx]
    return Orientations(
        rotations=rotation(phi, theta, gamma),
        phi=phi,
        theta=theta,
        gamma=gamma,
        direction=d_idx,
        n_keys=int(uniq.size),
        n_keys_kept=int(kept.size),
        n_directions=int(dirs.size),
        n_yaws=n_yaw,
        yaw_period=period,
        n_points_out_of_range=n_out,
    )
