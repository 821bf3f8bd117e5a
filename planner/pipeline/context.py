"""The state of one :func:`planner.plan` run: inputs, trace, clock and artifacts."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.config import PlannerConfig
from planner.contact.check import ContactResult
from planner.gripper import Gripper
from planner.result import PlanResult, RankedCandidates, StageTrace
from planner.scene import Scene
from planner.single_cup.poses import SingleCupCandidates
from planner.stages.clustering import Clusters
from planner.stages.engines import Candidates
from planner.stages.normal_check import CheckedCandidates
from planner.stages.orientations import Orientations
from planner.stages.points import AffordablePoints
from planner.stages.voxel_grid import VoxelGrid


@dataclass(frozen=True)
class PlanArtifacts:
    """Intermediate results kept for the console's layers and for debugging.

    Attributes:
        points: the affordable points. grid: the voxel grid. orientations: the samples.
        offsets: (K, n, 3) kernel cup offsets. half_size: h.
        candidates: kernel hits before the normal check. checked: after it.
        clusters: the object clusters (None when not reached).
        single: the single-cup candidates when the fallback ran.
        contact: the contact stage's per-cup seal estimates and reasons, row for row with the
            final ranked list (None when the stage did not run).
    """

    points: AffordablePoints
    grid: VoxelGrid | None = None
    orientations: Orientations | None = None
    offsets: np.ndarray | None = None
    half_size: int = 0
    candidates: Candidates | None = None
    checked: CheckedCandidates | None = None
    clusters: Clusters | None = None
    single: SingleCupCandidates | None = None
    contact: ContactResult | None = None


class Clock:
    """Lap timer for the stage trace: milliseconds since the previous lap."""

    def __init__(self) -> None:
        self.t = time.perf_counter()

    def lap(self) -> float:
        now = time.perf_counter()
        ms = (now - self.t) * 1000.0
        self.t = now
        return ms


@dataclass
class RunContext:
    """One run of :func:`plan`: its inputs, the trace so far, the clock and the artifacts.

    Stages read their inputs from here and add their trace row with :meth:`record`, so that a
    new stage is one function taking the context rather than another long argument list.

    Attributes:
        scene, gripper, cfg: the run's inputs.
        trace: the stages recorded so far, in order.
        clock: lap timer; each :meth:`record` takes the time since the previous one.
        artifacts: the intermediate results so far (replaced, never mutated, as stages run).
    """

    scene: Scene
    gripper: Gripper
    cfg: PlannerConfig
    artifacts: PlanArtifacts
    trace: list[StageTrace] = field(default_factory=list)
    clock: Clock = field(default_factory=Clock)

    def record(
        self, name: str, count_in: int, count_out: int, unit: str, detail: dict[str, Any]
    ) -> StageTrace:
        """Append a trace row for the stage that just ended, timed since the previous one."""
        row = StageTrace(name, count_in, count_out, self.clock.lap(), unit, detail)
        self.trace.append(row)
        return row

    def keep(self, **artifacts: Any) -> None:
        """Replace some of the artifacts (a new :class:`PlanArtifacts`, never a mutation)."""
        self.artifacts = replace(self.artifacts, **artifacts)

    def finish(self, ranked: RankedCandidates | None, reason: str) -> PlanResult:
        return PlanResult(
            ranked,
            tuple(self.trace),
            reason,
            self.gripper.valve_channels,
            self.artifacts,
            self.scene.T_world_camera,
            self.gripper,
        )
