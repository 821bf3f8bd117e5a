"""Stage 9: the single-cup fallback, when no multiple-cup grasp exists (or in single mode)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from planner.config import PlannerConfig
from planner.gripper import Gripper
from planner.result import PlanResult, RankedCandidates, StageTrace
from planner.scene import Scene
from planner.single_cup.goals import contact_fallback, goal_points, single_rows
from planner.single_cup.poses import (
    SingleCupCandidates,
    TrajectoryCost,
    checked_cost,
    checked_pose,
    pose_distance_cost,
    single_cup,
    within_cone,
)
from planner.stages.clustering import Clusters
from planner.stages.normal_check import cup_centers
from planner.stages.points import AffordablePoints
from planner.stages.ranking import evaluate


class RunArtifacts(Protocol):
    """What stage 9 reads of a run's artifacts (:class:`planner.pipeline.context.PlanArtifacts`)."""

    @property
    def points(self) -> AffordablePoints: ...


class PlanRun(Protocol):
    """What stage 9 reads and writes of a plan's run (:class:`planner.pipeline.context.RunContext`):
    a Protocol, so that the stage does not import the pipeline that calls it."""

    @property
    def scene(self) -> Scene: ...

    @property
    def gripper(self) -> Gripper: ...

    @property
    def cfg(self) -> PlannerConfig: ...

    @property
    def artifacts(self) -> RunArtifacts: ...

    def record(
        self, name: str, count_in: int, count_out: int, unit: str, detail: dict[str, Any]
    ) -> StageTrace: ...

    def finish(self, ranked: RankedCandidates | None, reason: str) -> PlanResult: ...

    def keep(self, **artifacts: Any) -> None: ...


def finish_single(
    ctx: PlanRun,
    clusters: Clusters,
    tcp_pose: tuple[np.ndarray, np.ndarray] | None,
    trajectory_cost: TrajectoryCost | None,
    reason: str,
) -> PlanResult:
    """The single-cup fallback (Stage 9) and its ranked list."""
    pts, gripper = ctx.artifacts.points, ctx.gripper
    goal = None
    if ctx.cfg.contact:
        # The goal is the best point whose cup seals with a clear cylinder, on its fitted plane.
        g, goal, found = contact_fallback(
            pts, ctx.scene.depth, ctx.scene.K, clusters.labels, gripper, ctx.cfg
        )
        ctx.record("fallback contact", found["goals_tried"], int(g is not None), "goals", found)
        if g is None:
            ctx.record("fallback", 0, 0, "single-cup poses", {"reason": "no goal sealed"})
            return ctx.finish(
                None, reason + "; no single-cup fallback: no goal point passed the contact stage"
            )
        single = _fallback(goal_points(pts, g, goal), gripper, ctx.cfg, tcp_pose, trajectory_cost)
        single = replace(single, goal=g) if single is not None else None
    else:
        # Goals only within the search's cone (the contact fallback above chose its goal so).
        cone = within_cone(pts.normals, ctx.cfg.theta_max_deg)
        in_cone = replace(pts, normals=np.where(cone[:, None], pts.normals, 0.0))
        single = _fallback(in_cone, gripper, ctx.cfg, tcp_pose, trajectory_cost)
    ctx.keep(single=single)
    if single is None:
        ctx.record(
            "fallback",
            0,
            0,
            "single-cup poses",
            {"reason": "no affordable point has a surface normal"},
        )
        return ctx.finish(None, reason + "; no single-cup fallback: no point has a surface normal")
    n = gripper.n_cups
    active = np.zeros((single.cup.size, n), dtype=bool)
    active[np.arange(single.cup.size), single.cup] = True
    centers = cup_centers(single.rotations, single.positions, gripper.cup_positions)
    # With the contact stage, the object is the cluster under the cup's disc, not its centre.
    held = active * goal.label[0, 0] if goal is not None else None
    n_obj, scores = evaluate(centers, active, clusters, ctx.scene.K, held)
    angles = np.degrees(
        np.stack(
            [
                np.full(single.cup.size, single.phi),
                np.full(single.cup.size, single.theta),
                single.gamma,
            ],
            axis=1,
        )
    )
    ranked = RankedCandidates(
        single.positions,
        single.rotations,
        centers,
        active,
        n_obj,
        scores,
        np.zeros(single.cup.size),
        angles,
        "single",
        gripper.name,
        gripper.digest,
    )
    if goal is not None:
        ctx.keep(contact=single_rows(goal, ranked))
    ctx.record(
        "fallback",
        pts.count,
        ranked.count,
        "single-cup poses",
        {
            "goal_pixel_row_col": pts.pixels[single.goal].tolist(),
            "goal_affordance": float(pts.affordance[single.goal]),
            "best_cup": int(single.cup[0]),
            "best_cost": float(single.cost[0]),
        },
    )
    return ctx.finish(ranked, reason)


def _fallback(
    pts: AffordablePoints,
    gripper: Gripper,
    cfg: PlannerConfig,
    tcp_pose: tuple[np.ndarray, np.ndarray] | None,
    trajectory_cost: TrajectoryCost | None,
) -> SingleCupCandidates | None:
    if trajectory_cost is None:
        p0, r0 = checked_pose(tcp_pose)
        trajectory_cost = pose_distance_cost(p0, r0, cfg.fallback_rotation_weight)
    return single_cup(
        pts.points,
        pts.normals,
        pts.affordance,
        gripper.cup_positions,
        cfg.angle_step_deg,
        checked_cost(trajectory_cost),
    )
