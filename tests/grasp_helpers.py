"""Grasps built by hand for tests that judge them (the evaluation, the seal judge)."""

from __future__ import annotations

import numpy as np

from planner.result import Grasp


def two_cup_grasp(
    position: np.ndarray,
    rotation: np.ndarray,
    cup_centers: np.ndarray,
    active: tuple[bool, bool],
    kind: str,
) -> Grasp:
    """A grasp of the two-cup gripper (valve channels 0 and 1) on one object: TCP
    ``position`` (3,) and ``rotation`` (3, 3), ``cup_centers`` (2, 3), camera frame, metres;
    score 1, no approach error."""
    return Grasp(
        position=position,
        rotation=rotation,
        cup_centers=cup_centers,
        active=np.array(active),
        valve_channels=(0, 1),
        n_objects=1,
        score=1.0,
        scores=(1.0, 0.0, 0.0),
        kind=kind,
        approach_error_deg=0.0,
        angles_deg=(0.0, 0.0, 0.0),
    )
