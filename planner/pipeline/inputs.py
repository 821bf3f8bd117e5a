"""Checks of what a caller hands to :func:`planner.plan` beyond the scene, gripper and config
(which validate themselves): their types, the TCP pose and the trajectory cost."""

from __future__ import annotations

from planner._moved import moved_names
from planner.config import PlannerConfig
from planner.errors import ConfigError, GripperError, SceneError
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


# The names this module held before the split, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
