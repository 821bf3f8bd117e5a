"""What binds an approval to a grasp: a hash of the exact pose and cups the operator saw, and
the check that a grasp was planned for the cell's gripper."""

from __future__ import annotations

import hashlib
import json
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from planner.gripper import Gripper
    from planner.result import Grasp


def grasp_hash(grasp: Grasp) -> str:
    """Hex sha256 of the TCP pose (rounded to 10 micrometres and 1e-6 of the rotation, so that
    a round trip through JSON gives the same hash), the cup activation, the valve channels and
    the gripper digest the grasp carries."""
    pos = (np.round(np.asarray(grasp.position, dtype=np.float64), 5) + 0.0).tolist()
    rot = (np.round(np.asarray(grasp.rotation, dtype=np.float64), 6) + 0.0).tolist()
    body = {
        "position": pos,
        "rotation": rot,
        "active": [bool(a) for a in np.asarray(grasp.active)],
        "valve_channels": [int(c) for c in grasp.valve_channels],
        "gripper": str(getattr(grasp, "gripper_digest", "")),
        "frame": grasp.frame,
    }
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def gripper_mismatch(grasp: Grasp, gripper: Gripper) -> str:
    """Why ``grasp`` cannot be executed with ``gripper`` ("" when it can): another cup count,
    other valve channels, or another gripper's digest."""
    n = int(np.asarray(grasp.active).shape[0])
    if n != gripper.n_cups:
        return (
            f"the grasp has {n} cups but the cell's gripper {gripper.name!r} has "
            f"{gripper.n_cups}; plan with the cell's gripper"
        )
    if tuple(int(c) for c in grasp.valve_channels) != tuple(gripper.valve_channels):
        return (
            f"the grasp's valve channels {list(grasp.valve_channels)} are not the cell's "
            f"gripper's {list(gripper.valve_channels)}"
        )
    g_digest = getattr(grasp, "gripper_digest", None)
    c_digest = getattr(gripper, "digest", None)
    if g_digest is not None and c_digest is not None and g_digest != c_digest:
        name = getattr(grasp, "gripper_name", "") or "another gripper"
        return (
            f"the grasp was planned for {name!r} (digest {str(g_digest)[:12] or 'none'}), the "
            f"cell's gripper is {gripper.name!r} (digest {str(c_digest)[:12]})"
        )
    return ""
