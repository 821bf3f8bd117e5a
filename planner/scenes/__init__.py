"""Constructed scenes: primitives rendered with Open3D ray casting, with ground truth."""

from planner.scenes.builtin import BUILTIN_SCENES, builtin_scene
from planner.scenes.primitives import Box, Cylinder, Sphere, render

__all__ = ["BUILTIN_SCENES", "Box", "Cylinder", "Sphere", "builtin_scene", "render"]
