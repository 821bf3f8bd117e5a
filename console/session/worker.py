"""Planning off the UI's event loop: one worker thread; a newer request supersedes an older.

What plans a job is pluggable: :func:`plan_in_process` (the default) or a planner service
client (:class:`console.session.service_planner.ServicePlanner`); the screens get a
:class:`~planner.PlanResult` either way.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from console.session.latest import Newest
from planner import Gripper, PlannerConfig, PlanResult, Scene, plan


@dataclass(frozen=True)
class PlanJob:
    """One request: what to plan and when it was asked for.

    Attributes:
        seq: the request's sequence number (newer is larger).
        scene, gripper, config: what to plan.
        asked: ``time.perf_counter()`` seconds when it was asked for.
        kwargs: further :func:`planner.plan` arguments (the trajectory cost).
        scene_id: the console's id of ``scene``.
        frame: live mode: the camera frame (:class:`robot_bridge.protocol.frames.DepthFrame`)
            the scene was made from, else None.
        frame_scene: the scene is the frame's own, unchanged (its own affordance map), so a
            planner service that has the frame may be told its id instead of getting the scene.
    """

    seq: int
    scene: Scene
    gripper: Gripper
    config: PlannerConfig
    asked: float
    kwargs: dict[str, Any]
    scene_id: str = ""
    frame: Any = None
    frame_scene: bool = False


PLANNERS = ("inprocess", "zenoh")
"""Where the console plans (``--planner``): here, or through the cell's planner service."""

Planner = Callable[[PlanJob], PlanResult]
"""Plans one job; raises (a :class:`~planner.MulticupError` saying why) when it cannot."""


def plan_in_process(job: PlanJob) -> PlanResult:
    """The job planned here, by :func:`planner.plan`."""
    return plan(job.scene, job.gripper, job.config, **job.kwargs)


class PlanWorker:
    """Runs ``planner`` in a background thread. Only the latest request is kept: submitting while
    a plan runs replaces any waiting request, and a result whose request was superseded is
    dropped instead of drawn. ``on_done(job, result, error, ms)`` runs in the worker thread."""

    def __init__(
        self,
        on_done: Callable[[PlanJob, PlanResult | None, Exception | None, float], None],
        planner: Planner = plan_in_process,
    ):
        self.on_done = on_done
        self.planner = planner
        # Live frames arrive faster than a plan may take: there a finished plan is still shown
        # (it is newer than the one on screen) while the newest frame waits its turn; dropping
        # it would starve the screen.
        self.drop_finished_superseded = True
        self._jobs: Newest[PlanJob] = Newest()
        self._lock = threading.Lock()
        self._seq = 0
        self.superseded = 0
        self._thread = threading.Thread(target=self._run, name="planner", daemon=True)
        self._thread.start()

    def submit(
        self,
        scene: Scene,
        gripper: Gripper,
        config: PlannerConfig,
        scene_id: str = "",
        frame: Any = None,
        frame_scene: bool = False,
        **kwargs: Any,
    ) -> int:
        """Ask for a plan (see :class:`PlanJob` for the arguments); returns its sequence number."""
        with self._lock:
            self._seq += 1
            job = PlanJob(
                self._seq,
                scene,
                gripper,
                config,
                time.perf_counter(),
                kwargs,
                scene_id,
                frame,
                frame_scene,
            )
            if self._jobs.put(job):
                self.superseded += 1
            return job.seq

    @property
    def latest(self) -> int:
        with self._lock:
            return self._seq

    def _run(self) -> None:
        while (job := self._jobs.take()) is not None:
            result: PlanResult | None = None
            error: Exception | None = None
            try:
                result = self.planner(job)
            except Exception as exc:  # shown to the operator as a notification
                error = exc
            if self._jobs.closed:  # the console is shutting down: nothing to draw on
                return
            with self._lock:
                if job.seq != self._seq and self.drop_finished_superseded:
                    self.superseded += 1
                    continue
            self.on_done(job, result, error, (time.perf_counter() - job.asked) * 1000)

    def close(self) -> None:
        self._jobs.close()
