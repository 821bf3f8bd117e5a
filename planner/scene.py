"""A captured scene: depth, intrinsics, affordance, optional colour and camera pose."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner._moved import moved_names
from planner.affordance.analytic import analytic_affordance
from planner.errors import InputFileError, SceneError
from planner.geometry.validation import (
    validate_affordance,
    validate_color,
    validate_depth,
    validate_intrinsics,
    validate_transform,
)
from planner.scene_npz import MAX_NPZ_BYTES, check_scene_npz


@dataclass(frozen=True)
class Scene:
    """One RGB-D capture with its affordance map.

    Attributes:
        depth: (H, W) float32, metres along the optical axis, 0 = no reading.
        K: (3, 3) float64 pinhole intrinsics (OpenCV convention).
        affordance: (H, W) float32 in [0, 1], single-cup suction affordance.
        color: (H, W, 3) uint8 or None.
        T_world_camera: (4, 4) camera-to-world transform or None (results stay in the camera frame).
        name: label for traces and the console.
        truth: optional ground-truth arrays of generated scenes (object-id map, normals, ...).
    """

    depth: np.ndarray
    K: np.ndarray
    affordance: np.ndarray
    color: np.ndarray | None = None
    T_world_camera: np.ndarray | None = None
    name: str = "scene"
    truth: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.depth.shape[0]), int(self.depth.shape[1]))

    @classmethod
    def from_arrays(
        cls,
        depth: np.ndarray,
        K: np.ndarray,
        affordance: np.ndarray | str | None = None,
        color: np.ndarray | None = None,
        T_world_camera: np.ndarray | None = None,
        name: str = "scene",
        cup_radius: float = 0.01,
        truth: dict[str, np.ndarray] | None = None,
    ) -> Scene:
        """Validate and wrap arrays.

        ``affordance`` may be an (H, W) map, or ``"analytic"`` (or None) to estimate a seal
        quality from the depth alone for cups of ``cup_radius`` metres.
        """
        d = validate_depth(depth)
        k = validate_intrinsics(K)
        if affordance is None or (isinstance(affordance, str) and affordance == "analytic"):
            aff = analytic_affordance(d, k, cup_radius=cup_radius)
        elif isinstance(affordance, str):
            raise SceneError(
                f"affordance: found {affordance!r}, expected an (H, W) array or 'analytic'"
            )
        else:
            aff = validate_affordance(affordance, d.shape)
        c = validate_color(color, d.shape) if color is not None else None
        t = (
            validate_transform(T_world_camera, "T_world_camera")
            if T_world_camera is not None
            else None
        )
        return cls(
            depth=d,
            K=k,
            affordance=aff,
            color=c,
            T_world_camera=t,
            name=name,
            truth=dict(truth or {}),
        )

    def with_affordance(self, affordance: np.ndarray) -> Scene:
        """The same capture with another affordance map."""
        return Scene(
            self.depth,
            self.K,
            validate_affordance(affordance, self.shape),
            self.color,
            self.T_world_camera,
            self.name,
            self.truth,
        )

    def save(self, path: str | Path) -> None:
        """Write the project's ``.npz`` layout (keys: depth, K, affordance, [color],
        [T_world_camera], name, truth_* for ground truth)."""
        arrays: dict[str, Any] = {
            "depth": self.depth,
            "K": self.K,
            "affordance": self.affordance,
            "name": np.array(self.name),
        }
        if self.color is not None:
            arrays["color"] = self.color
        if self.T_world_camera is not None:
            arrays["T_world_camera"] = self.T_world_camera
        for key, value in self.truth.items():
            arrays[f"truth_{key}"] = value
        np.savez_compressed(Path(path), **arrays)

    @classmethod
    def load(cls, path: str | Path, max_bytes: int | None = None) -> Scene:
        """Read the project's ``.npz`` layout written by :meth:`save`. The layout is checked
        from the members' headers first (:func:`planner.scene_npz.check_scene_npz`, at most
        ``max_bytes`` inflated, by default :data:`~planner.scene_npz.MAX_NPZ_BYTES`), so a
        wrong or oversized file is refused before any array is inflated."""
        p = Path(path)
        if not p.is_file():
            raise InputFileError(f"scene file {str(p)!r}: not found, expected a .npz file")
        headers = check_scene_npz(p, MAX_NPZ_BYTES if max_bytes is None else max_bytes)
        try:
            with np.load(p, allow_pickle=False) as data:
                arrays = {k: data[k] for k in headers}
        except Exception as exc:
            # Corrupt archives fail in many ways (BadZipFile, EOFError, zlib.error, CRC and
            # header ValueErrors, NotImplementedError for odd compression): all mean "not a
            # readable .npz", and none may escape as anything but the project's error.
            raise InputFileError(
                f"scene file {str(p)!r}: not a readable .npz ({type(exc).__name__}: {exc}), "
                "expected a file written by Scene.save"
            ) from exc
        truth = {k[len("truth_") :]: v for k, v in arrays.items() if k.startswith("truth_")}
        return cls.from_arrays(
            arrays["depth"],
            arrays["K"],
            arrays["affordance"],
            arrays.get("color"),
            arrays.get("T_world_camera"),
            _scene_name(arrays.get("name"), p.stem),
            truth=truth,
        )


def _scene_name(value: np.ndarray | None, default: str) -> str:
    """The ``name`` entry of a scene file: a string array, else the file's stem."""
    if value is None or value.dtype.kind not in "US" or value.size != 1:
        return default
    return str(value.reshape(()))[:200]


def apply_affordance(scene: Scene, affordance: str | None, cup_radius: float = 0.01) -> Scene:
    """``scene`` with the map ``affordance`` names: None, "file" or "truth" keep the scene's
    own (the file's, or a generated bin's ground truth); "analytic" the depth-only estimate;
    "learned" / "learned:FILE" the learned map of the shipped / another model. Both estimates
    lose the support plane (the tote floor, :func:`planner.affordance.background.support_mask`) when
    the scene has a camera pose."""
    if affordance in (None, "file", "truth"):
        return scene
    if affordance == "analytic" or affordance.startswith("learned"):
        from planner.affordance.background import support_mask

        # Neither estimate knows what is an object: both lose the tote floor.
        keep = ~support_mask(scene.depth, scene.K, scene.T_world_camera)
        if affordance == "analytic":
            return scene.with_affordance(
                analytic_affordance(scene.depth, scene.K, cup_radius, mask=keep)
            )
        from planner.affordance.learned import learned_affordance, parse_learned

        model = parse_learned(affordance)
        return scene.with_affordance(
            learned_affordance(scene.depth, scene.K, scene.color, model, mask=keep)
        )
    raise InputFileError(
        f"--affordance: found {affordance!r}, expected file, truth, analytic, learned or "
        "learned:FILE"
    )


# The names this module held before the split, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
