"""Stage 9: the single-cup fallback when no multiple-cup grasp survives.

The goal is the affordable point with the highest affordance whose approach -n lies within
the search's cone (``theta_max_deg`` of the optical axis); the approach is -n there. For
every cup i and yaw sample the TCP pose that puts cup i on the goal is a candidate; the one
with the shortest trajectory from the robot's current TCP pose wins.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.compute.short_axes import lengths
from planner.errors import MotionInputError
from planner.result import rotation_angle
from planner.stages.orientations import direction_angles, rotation

TrajectoryCost = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(K, 3) TCP positions and (K, 3, 3) rotations, camera frame -> (K,) cost, lower is better."""


def pose_distance_cost(
    tcp_position: np.ndarray, tcp_rotation: np.ndarray, metres_per_radian: float
) -> TrajectoryCost:
    """Translation distance plus ``metres_per_radian`` per radian of rotation from a pose."""

    def cost(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        trans = np.linalg.norm(positions - tcp_position, axis=1)
        return trans + metres_per_radian * rotation_angle(tcp_rotation[None], rotations)

    return cost


def within_cone(normals: np.ndarray, theta_max_deg: float) -> np.ndarray:
    """(N,) bool: points whose approach (-normal, (N, 3) towards the camera) is within
    ``theta_max_deg`` of the optical axis, the cone the multiple-cup search samples too. A
    tote's inner wall, flat and so scored high by a depth-only map, is approached sideways
    (90 deg): the fallback must not take it either."""
    return -normals[:, 2] >= math.cos(math.radians(theta_max_deg)) - 1e-9


@dataclass(frozen=True)
class SingleCupCandidates:
    """Single-cup poses, cheapest first.

    Attributes:
        goal: index of the goal point among the affordable points.
        positions: (K, 3) metres. rotations: (K, 3, 3). cup: (K,) the active cup.
        cost: (K,) trajectory cost. gamma: (K,) yaw, radians.
        phi, theta: approach angles at the goal, radians.
    """

    goal: int
    positions: np.ndarray
    rotations: np.ndarray
    cup: np.ndarray
    cost: np.ndarray
    gamma: np.ndarray
    phi: float
    theta: float


def single_cup(
    points: np.ndarray,
    normals: np.ndarray,
    affordance: np.ndarray,
    cup_positions: np.ndarray,
    angle_step_deg: float,
    cost: TrajectoryCost,
) -> SingleCupCandidates | None:
    """``points``/``normals``: (N, 3); ``affordance``: (N,). None when no point has a normal."""
    known = lengths(normals) > 0.5
    if not known.any():
        return None
    # Highest affordance first; among equals the earliest pixel, so the choice is repeatable.
    score = np.where(known, affordance, -1.0)
    goal = int(np.argmax(score))
    phi, theta = direction_angles(-normals[goal][None])
    n_yaw = max(1, round(360.0 / angle_step_deg))
    gamma = 2 * math.pi * np.arange(n_yaw) / n_yaw
    n = cup_positions.shape[0]
    rots = rotation(np.full(n_yaw, phi[0]), np.full(n_yaw, theta[0]), gamma)
    rot_all = np.repeat(rots, n, axis=0)
    cup = np.tile(np.arange(n), n_yaw)
    pos = points[goal] - np.einsum("kab,kb->ka", rot_all, cup_positions[cup])
    c = np.asarray(cost(pos, rot_all), dtype=np.float64)
    order = np.argsort(c, kind="stable")
    return SingleCupCandidates(
        goal=goal,
        positions=pos[order],
        rotations=rot_all[order],
        cup=cup[order],
        cost=c[order],
        gamma=np.repeat(gamma, n)[order],
        phi=float(phi[0]),
        theta=float(theta[0]),
    )


def checked_pose(tcp_pose: object) -> tuple[np.ndarray, np.ndarray]:
    """The caller's TCP pose as finite (3,) metres and a (3, 3) rotation; the camera's if None."""
    if tcp_pose is None:
        return np.zeros(3), np.eye(3)
    pair: Any = tcp_pose
    try:
        p0, r0 = pair
        p = np.asarray(p0, dtype=np.float64)
        r = np.asarray(r0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionInputError(
            f"tcp_pose: found {type(tcp_pose).__name__} ({exc}), expected (position (3,), "
            "rotation (3, 3))"
        ) from exc
    if p.shape != (3,) or r.shape != (3, 3) or not (np.isfinite(p).all() and np.isfinite(r).all()):
        raise MotionInputError(
            f"tcp_pose: found shapes {p.shape} and {r.shape}, expected finite (3,) metres "
            "and a (3, 3) rotation"
        )
    if np.abs(p).max() > MAX_TCP_DISTANCE or not np.allclose(r @ r.T, np.eye(3), atol=1e-4):
        raise MotionInputError(
            f"tcp_pose: found position {p.tolist()} and a rotation with det "
            f"{np.linalg.det(r):.3g}, expected metres within {MAX_TCP_DISTANCE:g} of the "
            "camera and an orthonormal rotation"
        )
    return p, r


def checked_cost(cost: TrajectoryCost) -> TrajectoryCost:
    """The caller's cost, checked: (K,) real numbers, +inf for an unreachable pose, no NaN."""

    def checked(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        raw = cost(positions, rotations)
        try:
            c = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MotionInputError(
                f"trajectory_cost: returned {type(raw).__name__} ({exc}), expected "
                f"({positions.shape[0]},) numbers"
            ) from exc
        if c.shape != (positions.shape[0],):
            raise MotionInputError(
                f"trajectory_cost: returned shape {c.shape}, expected ({positions.shape[0]},)"
            )
        bad = np.isnan(c) | (c == -np.inf)
        if bad.any():
            raise MotionInputError(
                f"trajectory_cost: returned {int(bad.sum())} NaN or -inf value(s), expected "
                "real numbers (+inf for an unreachable pose)"
            )
        return c

    return checked


MAX_TCP_DISTANCE = 1000.0
"""Metres: a TCP pose farther from the camera than this is a unit or frame mistake."""
