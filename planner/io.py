"""The file readers' public path: the Suction FCN layout, GraspNet-style PNGs and the project's
``.npz`` (documented as ``planner.io.load_suction_fcn``). They live in
:mod:`planner.sources.files`; this module names them here, without a warning."""

from planner.sources.files import (
    SUCTION_FCN_FILES,
    load_graspnet,
    load_scene,
    load_suction_fcn,
    read_intrinsics,
    read_png,
    suction_fcn_postprocess,
)

__all__ = [
    "SUCTION_FCN_FILES",
    "load_graspnet",
    "load_scene",
    "load_suction_fcn",
    "read_intrinsics",
    "read_png",
    "suction_fcn_postprocess",
]
