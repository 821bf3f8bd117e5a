"""The console planning through the cell's planner service (``--planner zenoh``).

A :class:`ServicePlanner` is a :data:`console.session.worker.Planner`: it sends the job as a
``plan_request`` (:mod:`robot_bridge.service.planner_service`) and turns the ``plan_reply`` back
into a :class:`~planner.PlanResult`, so the screens are those of the in-process planner. What the
reply carries (the ranked grasps exactly as ``multicup plan --json`` writes them, the trace,
the why-line and the contact stage's seal estimates) rebuilds the grasp list, the selected
grasp with its contact discs, the candidates and the trace. The point cloud, the voxel grid and
the clusters (which take picked objects out of a stored scene) are rebuilt here from the scene
the console already has, while the worker plans: the same scene and parameters give the same
cells. The kernel hits and the hits the normal check dropped are not sent (thousands of cells
per plan); those two layers stay empty.

The single-cup fallback's choice of cup and yaw uses the worker's default cost: the console's
joint-space cost from the arm's current pose cannot travel in a request.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from console.session.worker import PlanJob
from planner import MulticupError, PlannerConfig, PlanResult, Scene
from planner.result import RankedCandidates, StageTrace
from planner.stages.clustering import Clusters, cluster_points
from planner.stages.points import AffordablePoints, affordable_points
from planner.stages.voxel_grid import VoxelGrid, voxelize

TIMEOUT_S = 10.0
"""Seconds to wait for one worker's reply (array_4x4 plans in about 3 s here)."""


class PlannerServiceError(MulticupError):
    """The planner service gave no plan: no worker alive, no reply in time, or a refusal."""


@dataclass(frozen=True)
class ContactSeals:
    """The reply's ``contact`` field.

    Attributes:
        seal: (C, n) float seal estimate in [0, 1] of each cup of each listed grasp.
        lip_height: (C, n) metres each cup's lip contact lies beyond the TCP plane.
    """

    seal: np.ndarray
    lip_height: np.ndarray

    @property
    def count(self) -> int:
        return int(self.seal.shape[0])


@dataclass(frozen=True)
class ServiceArtifacts:
    """What the layers read from :attr:`PlanResult.artifacts`, for a plan made by a worker.

    Attributes:
        worker: the worker that planned it.
        points, grid, clusters: rebuilt here from the scene (see the module docstring).
        contact: the seal estimates of the listed grasps (None without the contact stage).
        candidates, checked, orientations: not sent by the service; always None.
    """

    worker: str
    points: AffordablePoints
    grid: VoxelGrid
    clusters: Clusters
    contact: ContactSeals | None
    candidates: None = None
    checked: None = None
    orientations: None = None


def config_overrides(config: PlannerConfig) -> dict[str, Any]:
    """The request's ``config``: the fields that differ from the defaults."""
    default = PlannerConfig()
    return {
        f.name: getattr(config, f.name)
        for f in fields(config)
        if getattr(config, f.name) != getattr(default, f.name)
    }


Local = tuple[AffordablePoints, VoxelGrid, Clusters]
"""What the console rebuilds from the scene: stage 1's points, the voxel grid, the clusters."""


def local_artifacts(scene: Scene, config: PlannerConfig) -> Local:
    """Stage 1, the voxel grid and the clusters of ``scene``, as the worker computes them."""
    pts = affordable_points(scene, config)
    grid = voxelize(pts.points, config.voxel_size, config.min_points_per_voxel)
    return pts, grid, cluster_points(pts, scene.depth, config)


def ranked_from_grasps(grasps: list[dict[str, Any]]) -> RankedCandidates | None:
    """The reply's ``grasps`` (``Grasp.to_dict`` rows, best first) as the ranked arrays."""
    if not grasps:
        return None

    def col(key: str) -> np.ndarray:
        return np.array([g[key] for g in grasps], dtype=float)

    first = grasps[0]
    return RankedCandidates(
        positions=col("position_m"),
        rotations=col("rotation"),
        cup_centers=col("cup_centers_m"),
        active=np.array([g["active"] for g in grasps], dtype=bool),
        n_objects=np.array([g["n_objects"] for g in grasps], dtype=np.int64),
        scores=np.array([[g["scores"][k] for k in ("J_d", "J_v", "J_o")] for g in grasps]),
        approach_error_deg=col("approach_error_deg"),
        angles_deg=np.array(
            [[g["angles_deg"][k] for k in ("phi", "theta", "gamma")] for g in grasps]
        ),
        kind=first["kind"],
        gripper_name=first["gripper"]["name"],
        gripper_digest=first["gripper"]["digest"],
    )


def result_from_reply(reply: dict[str, Any], job: PlanJob, local: tuple[Any, ...]) -> PlanResult:
    """An ``ok`` reply to ``job`` as the result the screens draw; ``local`` is what
    :func:`local_artifacts` gave for the job's scene."""
    pts, grid, clusters = local
    contact = reply.get("contact")
    seals = (
        None
        if contact is None
        else ContactSeals(
            np.array(contact["seal"], float), np.array(contact["lip_height_m"], float)
        )
    )
    trace = tuple(
        StageTrace(s["name"], s["count_in"], s["count_out"], s["ms"], s["unit"], s["detail"])
        for s in reply["trace"]
    )
    return PlanResult(
        ranked=ranked_from_grasps(reply["grasps"]),
        trace=trace,
        reason=reply["reason"],
        valve_channels=job.gripper.valve_channels,
        artifacts=ServiceArtifacts(str(reply.get("worker", "")), pts, grid, clusters, seals),
        T_world_camera=job.scene.T_world_camera,
        gripper=job.gripper,
    )


class ServicePlanner:
    """Plans jobs through the planner service of ``cell`` on a Zenoh ``session``.

    A live frame that the workers also received is named by its id; any other scene (a stored
    one, or a frame with another affordance map) rides along, encoded, as the attachment.
    Every failure raises :class:`PlannerServiceError` with what to do.
    """

    def __init__(
        self, session: Any, cell: str, timeout_s: float = TIMEOUT_S, client: Any = None
    ) -> None:
        from robot_bridge.service.planner_service import MAX_GRASPS, PlannerClient

        self.cell = cell
        self.timeout_s = timeout_s
        self.max_grasps = MAX_GRASPS
        self.client = client if client is not None else PlannerClient(session, cell)
        self._encoded: tuple[Scene, bytes] | None = None

    def __call__(self, job: PlanJob) -> PlanResult:
        box: list[Any] = []
        # The local layers are computed while the worker plans (another process).
        local = threading.Thread(target=lambda: box.append(_try(local_artifacts, job)))
        local.start()
        try:
            reply = self._ask(job)
        finally:
            local.join()
        if isinstance(box[0], Exception):
            raise box[0]
        return result_from_reply(reply, job, box[0])

    def _ask(self, job: PlanJob) -> dict[str, Any]:
        from robot_bridge.protocol.frames import encode_frame

        if job.frame is not None and job.frame_scene:
            reply = self._request(job, frame_id=job.frame.frame_id)
            if not reply.get("frame_unknown"):
                return self._checked(reply, job)
            # The worker missed this frame or dropped it already: send it along (a new id,
            # since the refusal is the old id's recorded answer).
            return self._checked(self._request(job, frame=encode_frame(job.frame)), job)
        return self._checked(self._request(job, frame=self._scene_bytes(job.scene)), job)

    def _request(self, job: PlanJob, **where: Any) -> dict[str, Any]:
        try:
            reply: dict[str, Any] = self.client.plan(
                gripper=job.gripper.name,
                config=config_overrides(job.config),
                timeout=self.timeout_s,
                retries=1,
                max_grasps=self.max_grasps,
                require_workers=True,
                **where,
            )
        except MulticupError as exc:
            raise PlannerServiceError(
                f"{exc}; or run the console with --planner inprocess"
            ) from exc
        return reply

    def _checked(self, reply: dict[str, Any], job: PlanJob) -> dict[str, Any]:
        worker = reply.get("worker") or "?"
        if not reply.get("ok"):
            raise PlannerServiceError(
                f"planner service: worker {worker} refused the request: {reply.get('reason')}"
            )
        got = (reply.get("gripper") or {}).get("digest")
        if got != job.gripper.digest:
            raise PlannerServiceError(
                f"planner service: worker {worker} planned for gripper "
                f"{(reply.get('gripper') or {}).get('name')!r} with digest {got}, the cell's "
                f"{job.gripper.name!r} has {job.gripper.digest}: the worker's preset differs; "
                "plan in-process (--planner inprocess) or give the worker the same preset"
            )
        return reply

    def _scene_bytes(self, scene: Scene) -> bytes:
        """``scene`` encoded once (float32 depth: no rounding) and kept for its re-plans."""
        from robot_bridge.protocol.frames import encode_frame, frame_from_scene

        if self._encoded is None or self._encoded[0] is not scene:
            raw = encode_frame(frame_from_scene(scene, self.cell), depth_scale=0)
            self._encoded = (scene, raw)
        return self._encoded[1]


def _try(fn: Any, job: PlanJob) -> Any:
    """``fn(job.scene, job.config)``, or the exception it raised (re-raised by the caller)."""
    try:
        return fn(job.scene, job.config)
    except Exception as exc:
        return exc
