"""multicup planner: multiple-suction-cup grasp planning by 3D convolution of a voxel grid
with cup-ID-encoded gripper kernels (Jiang et al., Robotics 13(6):85, 2024)."""

from planner import _moved
from planner.config import PlannerConfig, load_config
from planner.errors import (
    ConfigError,
    GripperError,
    InputFileError,
    MotionInputError,
    MulticupError,
    ResourceLimitError,
    SceneError,
)
from planner.gripper import Gripper, preset_names
from planner.pipeline.context import PlanArtifacts, RunContext
from planner.pipeline.run import plan
from planner.result import Grasp, PlanResult, RankedCandidates, StageTrace
from planner.scene import Scene

# The old module paths, for one release (planner/_moved.py).
_moved.install()

__all__ = [
    "ConfigError",
    "Grasp",
    "Gripper",
    "GripperError",
    "InputFileError",
    "MotionInputError",
    "MulticupError",
    "PlanArtifacts",
    "PlanResult",
    "PlannerConfig",
    "RankedCandidates",
    "ResourceLimitError",
    "RunContext",
    "Scene",
    "SceneError",
    "StageTrace",
    "load_config",
    "plan",
    "preset_names",
]
