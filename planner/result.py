"""What the planner returns: grasps, the ranked list and the stage trace."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Literal

import numpy as np

from planner.compute.short_axes import lengths
from planner.gripper import Gripper

GraspKind = Literal["multi", "single"]


@dataclass(frozen=True)
class Grasp:
    """One gripper pose with its cup activation, camera frame unless transformed.

    Attributes:
        position: (3,) metres, TCP position t.
        rotation: (3, 3) R; R[:, 2] is the approach axis (into the object).
        cup_centers: (n, 3) metres, C_i = R C0_i + t for every cup.
        active: (n,) bool, the cups to switch on.
        valve_channels: (n,) the valve channel of each cup (the gripper's).
        n_objects: distinct objects (clusters) under the active cups.
        score: J = J_d + J_v + J_o.
        scores: (J_d, J_v, J_o).
        kind: "multi" (two or more cups) or "single" (the single-cup fallback).
        approach_error_deg: angle between the approach axis and the mean surface normal
            (reversed) at the active cups.
        angles_deg: (phi, theta, gamma) of R = Rz(phi) Ry(theta) Rz(gamma), degrees.
        frame: "camera" or "world".
        gripper_name: name of the gripper the grasp was planned for ("" when unknown).
        gripper_digest: :attr:`planner.Gripper.digest` of that gripper ("" when unknown); the
            robot bridge refuses a grasp whose digest is not its cell's gripper's.
    """

    position: np.ndarray
    rotation: np.ndarray
    cup_centers: np.ndarray
    active: np.ndarray
    valve_channels: tuple[int, ...]
    n_objects: int
    score: float
    scores: tuple[float, float, float]
    kind: GraspKind
    approach_error_deg: float
    angles_deg: tuple[float, float, float]
    frame: str = "camera"
    gripper_name: str = ""
    gripper_digest: str = ""

    @property
    def approach(self) -> np.ndarray:
        """(3,) unit approach axis R[:, 2]."""
        return self.rotation[:, 2]

    @property
    def active_cups(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.active)]

    @property
    def active_channels(self) -> list[int]:
        return [self.valve_channels[i] for i in self.active_cups]

    def transformed(self, T: np.ndarray, frame: str = "world") -> Grasp:
        """The same grasp under the rigid (4, 4) transform ``T`` (e.g. camera-to-world)."""
        r, p = T[:3, :3], T[:3, 3]
        return replace(
            self,
            position=r @ self.position + p,
            rotation=r @ self.rotation,
            cup_centers=self.cup_centers @ r.T + p,
            frame=frame,
        )

    def to_dict(self) -> dict[str, Any]:
        """Strict JSON (non-finite numbers become null)."""
        return dict(_jsonable(self.json_fields()))

    def json_fields(self) -> dict[str, Any]:
        """:meth:`to_dict`'s fields with their numpy values as they are, for
        :func:`planner.strict_json.dumps`, which writes the same text faster."""
        return {
            "kind": self.kind,
            "frame": self.frame,
            "position_m": self.position,
            "rotation": self.rotation,
            "approach": self.approach,
            "angles_deg": {
                "phi": self.angles_deg[0],
                "theta": self.angles_deg[1],
                "gamma": self.angles_deg[2],
            },
            "cup_centers_m": self.cup_centers,
            "active": self.active,
            "active_cups": self.active_cups,
            "active_channels": self.active_channels,
            "n_objects": self.n_objects,
            "score": self.score,
            "scores": {"J_d": self.scores[0], "J_v": self.scores[1], "J_o": self.scores[2]},
            "approach_error_deg": self.approach_error_deg,
            "gripper": {"name": self.gripper_name, "digest": self.gripper_digest},
        }


@dataclass(frozen=True)
class StageTrace:
    """One pipeline stage.

    Attributes:
        name: stage name.
        count_in: items entering (points, cells, orientations or candidates; see ``unit``).
        count_out: items leaving.
        ms: wall time, milliseconds.
        unit: what the counts count.
        detail: stage facts (shapes, parameters) and, for filters, the drop reasons with counts.
    """

    name: str
    count_in: int
    count_out: int
    ms: float
    unit: str
    detail: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(_jsonable(self.json_fields()))

    def json_fields(self) -> dict[str, Any]:
        """:meth:`to_dict`'s fields with the detail's values as they are (see
        :meth:`Grasp.json_fields`)."""
        return {
            "name": self.name,
            "count_in": self.count_in,
            "count_out": self.count_out,
            "ms": round(self.ms, 3),
            "unit": self.unit,
            "detail": self.detail,
        }


def _jsonable(value: Any) -> Any:
    """``value`` with numpy types made plain and non-finite floats made None (strict JSON)."""
    kind = type(value)
    if kind is float:  # most leaves (poses, scores): take them without the checks below
        return value if math.isfinite(value) else None
    if kind is str:
        return value
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        # JSON has no NaN or infinity; null says "no number" (e.g. an unreachable cost).
        f = float(value)
        return f if math.isfinite(f) else None
    return value


@dataclass(frozen=True)
class RankedCandidates:
    """The ranked list as arrays (best first), from which :class:`Grasp` objects are built.

    Attributes:
        positions: (C, 3) metres. rotations: (C, 3, 3). cup_centers: (C, n, 3) metres.
        active: (C, n) bool. n_objects: (C,) int. scores: (C, 3) J_d, J_v, J_o.
        approach_error_deg: (C,). angles_deg: (C, 3) phi, theta, gamma.
        kind: "multi" or "single" for every row.
        gripper_name, gripper_digest: the gripper the rows were planned for, copied into
            every :class:`Grasp` built from them.
    """

    positions: np.ndarray
    rotations: np.ndarray
    cup_centers: np.ndarray
    active: np.ndarray
    n_objects: np.ndarray
    scores: np.ndarray
    approach_error_deg: np.ndarray
    angles_deg: np.ndarray
    kind: GraspKind
    gripper_name: str = ""
    gripper_digest: str = ""

    @property
    def count(self) -> int:
        return int(self.positions.shape[0])

    def grasp(self, i: int, valve_channels: tuple[int, ...]) -> Grasp:
        """Row ``i`` as a :class:`Grasp`, bound to the rows' gripper."""
        s = self.scores[i]
        return Grasp(
            position=self.positions[i],
            rotation=self.rotations[i],
            cup_centers=self.cup_centers[i],
            active=self.active[i],
            valve_channels=valve_channels,
            n_objects=int(self.n_objects[i]),
            score=float(s.sum()),
            scores=(float(s[0]), float(s[1]), float(s[2])),
            kind=self.kind,
            approach_error_deg=float(self.approach_error_deg[i]),
            angles_deg=tuple(float(a) for a in self.angles_deg[i]),  # type: ignore[arg-type]
            gripper_name=self.gripper_name,
            gripper_digest=self.gripper_digest,
        )


@dataclass(frozen=True)
class PlanResult:
    """The planner's answer.

    Attributes:
        ranked: the sorted candidates as arrays (None when there is no grasp at all).
        trace: the stages in order.
        reason: one line that says why there is no multiple-cup grasp (empty when there is).
        valve_channels: the gripper's valve channel per cup.
        artifacts: intermediate results (points, grid, candidates, clusters) for the console.
        T_world_camera: the scene's camera-to-world transform, if any.
        gripper: the gripper the plan was made for (name, cups, :attr:`~planner.Gripper.digest`);
            None only for results built by hand.
    """

    ranked: RankedCandidates | None
    trace: tuple[StageTrace, ...]
    reason: str
    valve_channels: tuple[int, ...]
    artifacts: Any = None
    T_world_camera: np.ndarray | None = None
    gripper: Gripper | None = None

    @cached_property
    def grasps(self) -> tuple[Grasp, ...]:
        """Every grasp, best first (built on first access)."""
        if self.ranked is None:
            return ()
        return tuple(self.ranked.grasp(i, self.valve_channels) for i in range(self.ranked.count))

    @property
    def best(self) -> Grasp | None:
        if self.ranked is None or self.ranked.count == 0:
            return None
        return self.ranked.grasp(0, self.valve_channels)

    @property
    def kind(self) -> GraspKind | None:
        return self.ranked.kind if self.ranked is not None and self.ranked.count else None

    @property
    def total_ms(self) -> float:
        return float(sum(s.ms for s in self.trace))

    def stage(self, name: str) -> StageTrace:
        for s in self.trace:
            if s.name == name:
                return s
        raise KeyError(f"no stage {name!r}; stages are {[s.name for s in self.trace]}")

    def best_in_world(self) -> Grasp | None:
        """The best grasp mapped by the scene's camera-to-world transform (camera frame if none)."""
        b = self.best
        if b is None or self.T_world_camera is None:
            return b
        return b.transformed(self.T_world_camera)

    def to_dict(self, max_grasps: int = 20) -> dict[str, Any]:
        """Strict JSON: ``json.dumps(..., allow_nan=False)`` accepts it."""
        return dict(_jsonable(self.json_fields(max_grasps)))

    def json_fields(self, max_grasps: int = 20) -> dict[str, Any]:
        """:meth:`to_dict`'s fields with numpy values as they are (see
        :meth:`Grasp.json_fields`); :meth:`to_json` writes them."""
        best = self.best
        g = self.gripper
        return {
            "gripper": None
            if g is None
            else {"name": g.name, "digest": g.digest, "cups": g.n_cups},
            "best": best.json_fields() if best is not None else None,
            "kind": self.kind,
            "reason": self.reason,
            "n_grasps": self.ranked.count if self.ranked is not None else 0,
            "grasps": [g.json_fields() for g in self.grasps[:max_grasps]],
            "trace": [s.json_fields() for s in self.trace],
            "total_ms": round(self.total_ms, 3),
        }

    def to_json(self, max_grasps: int = 20) -> bytes:
        """:meth:`to_dict` as strict JSON text (UTF-8), written by orjson
        (:mod:`planner.strict_json`): what ``json.loads`` reads back equals ``to_dict()``."""
        from planner.strict_json import dumps

        return dumps(self.json_fields(max_grasps))


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle, degrees, between (..., 3) vectors (not necessarily unit)."""
    na, nb = lengths(a), lengths(b)
    cos = np.einsum("...i,...i->...", a, b) / np.maximum(na * nb, 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def rotation_angle(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Geodesic angle, radians, between rotations (..., 3, 3)."""
    tr = np.einsum("...ij,...ij->...", ra, rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
