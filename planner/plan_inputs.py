"""Checks of what a caller hands to :func:`planner.plan` beyond the scene, gripper and config
(which validate themselves): their types, the TCP pose and the trajectory cost."""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.config import PlannerConfig
from planner.errors import ConfigError, GripperError, MotionInputError, SceneError
from planner.fallback import TrajectoryCost
from planner.gripper import Gripper
from planner.scene import Scene


def check_types(scene: object, gripper: object, cfg: object) -> None:
    for value, cls, err in (
        (scene, Scene, SceneError),
        (gripper, Gripper, GripperError),
        (cfg, PlannerConfig, ConfigError),
    ):
        if not isinstance(value, cls):
            raise err(f"plan(): found {type(value).__name__}, expected a {cls.__name__}")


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
