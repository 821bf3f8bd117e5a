"""``plan()``: the multiple-suction-cup grasp planner, stage by stage (Algorithm 1)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from planner.clustering import Clusters, cluster_points
from planner.config import PlannerConfig
from planner.engines import Candidates, dense_candidates, sparse_candidates
from planner.fallback import SingleCupCandidates, TrajectoryCost, pose_distance_cost, single_cup
from planner.gripper import Gripper
from planner.kernels import check_encodable, half_size, kernel_offsets
from planner.normal_check import CheckedCandidates, check_normals, cup_centers
from planner.orientations import Orientations, sample_orientations
from planner.points import AffordablePoints, affordable_points
from planner.ranking import evaluate, sort_order, suppress
from planner.result import PlanResult, RankedCandidates, StageTrace, angle_between_deg
from planner.scene import Scene
from planner.voxel_grid import VoxelGrid, voxelize


@dataclass(frozen=True)
class PlanArtifacts:
    """Intermediate results kept for the console's layers and for debugging.

    Attributes:
        points: the affordable points. grid: the voxel grid. orientations: the samples.
        offsets: (K, n, 3) kernel cup offsets. half_size: h.
        candidates: kernel hits before the normal check. checked: after it.
        clusters: the object clusters (None when not reached).
        single: the single-cup candidates when the fallback ran.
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


class _Clock:
    def __init__(self) -> None:
        self.t = time.perf_counter()

    def lap(self) -> float:
        now = time.perf_counter()
        ms = (now - self.t) * 1000.0
        self.t = now
        return ms


def plan(
    scene: Scene,
    gripper: Gripper,
    config: PlannerConfig | None = None,
    *,
    tcp_pose: tuple[np.ndarray, np.ndarray] | None = None,
    trajectory_cost: TrajectoryCost | None = None,
) -> PlanResult:
    """Plan a multiple-cup grasp, falling back to a single cup when none exists.

    Args:
        scene: depth, intrinsics and affordance (camera frame).
        gripper: cup layout and radius.
        config: planner parameters (defaults of planner-spec.md when None).
        tcp_pose: the robot's current TCP (position (3,) metres, rotation (3, 3)) in the camera
            frame, for the fallback's default trajectory cost; the camera pose when None.
        trajectory_cost: replaces the fallback's cost, e.g. joint-space distance from IK.

    Returns a :class:`PlanResult`; ``best`` is None (with the reason in the trace) when the
    scene has nothing to grasp. Raises :class:`planner.MulticupError` subclasses for bad input.
    """
    cfg = config if config is not None else PlannerConfig()
    check_encodable(gripper, cfg)
    trace: list[StageTrace] = []
    clock = _Clock()

    pts = affordable_points(scene, cfg)
    n_valid = int(np.count_nonzero(scene.depth > 0))
    trace.append(
        StageTrace(
            "points",
            n_valid,
            pts.count,
            clock.lap(),
            "pixels -> points",
            {
                "affordance_threshold": cfg.affordance_threshold,
                "normals": cfg.normals,
                "max_affordance": float(scene.affordance.max()) if scene.affordance.size else 0.0,
            },
        )
    )
    art: dict[str, Any] = {"points": pts}

    def finish(ranked: RankedCandidates | None, reason: str) -> PlanResult:
        return PlanResult(
            ranked,
            tuple(trace),
            reason,
            gripper.valve_channels,
            PlanArtifacts(**art),
            scene.T_world_camera,
        )

    if pts.count == 0:
        return finish(
            None,
            (
                f"no affordable point: no pixel with a depth reading has affordance > "
                f"{cfg.affordance_threshold} "
                f"(the highest is {trace[0].detail['max_affordance']:.3f})"
            ),
        )

    if cfg.mode == "single":
        clusters = _cluster_stage(pts, scene, cfg, trace, clock, art)
        return _finish_single(
            pts,
            gripper,
            cfg,
            tcp_pose,
            trajectory_cost,
            clusters,
            scene,
            trace,
            clock,
            art,
            finish,
            "single-cup mode: multiple cups not tried",
        )

    grid = voxelize(pts.points, cfg.voxel_size, cfg.min_points_per_voxel)
    art["grid"] = grid
    largest = int(np.bincount(grid.cell_of_point).max())
    trace.append(
        StageTrace(
            "voxel grid",
            pts.count,
            grid.n_occupied,
            clock.lap(),
            "points -> cells",
            {
                "shape": list(grid.shape),
                "voxel_size_mm": cfg.voxel_size * 1000,
                "min_points_per_voxel": cfg.min_points_per_voxel,
                "largest_cell_points": largest,
            },
        )
    )

    orients = sample_orientations(pts.normals, gripper.cup_positions, cfg)
    art["orientations"] = orients
    trace.append(
        StageTrace(
            "orientations",
            orients.n_keys,
            orients.count,
            clock.lap(),
            "normal entries -> orientations",
            {
                "entries_kept": orients.n_keys_kept,
                "directions": orients.n_directions,
                "yaws": orients.yaw_period,
                "yaw_lattice": orients.n_yaws,
                "symmetric_yaws_dropped": orients.n_yaws - orients.yaw_period,
                "points_steeper_than_theta_max": orients.n_points_out_of_range,
            },
        )
    )

    h = half_size(gripper, cfg.voxel_size)
    offsets = kernel_offsets(orients.rotations, gripper.cup_positions, cfg.voxel_size)
    art.update(offsets=offsets, half_size=h)
    trace.append(
        StageTrace(
            "kernels",
            orients.count,
            orients.count,
            clock.lap(),
            "orientations -> kernels",
            {
                "half_size": h,
                "kernel_shape": [2 * h + 1] * 3,
                "cups": gripper.n_cups,
            },
        )
    )

    same = cfg.tcp_domain == "same"
    if cfg.engine == "dense":
        cands = dense_candidates(
            grid, offsets, h, cfg.min_cups, same, cfg.dense_chunk, cfg.max_memory_bytes
        )
    else:
        cands = sparse_candidates(grid, offsets, h, cfg.min_cups, same, cfg.max_memory_bytes)
    art["candidates"] = cands
    pad = 0 if same else 2 * h
    tcp_cells = int(np.prod(np.array(grid.shape) + pad)) if grid.n_occupied else 0
    trace.append(
        StageTrace(
            "convolution",
            orients.count * tcp_cells,
            cands.count,
            clock.lap(),
            "(orientation, TCP cell) -> candidates",
            {
                "engine": cfg.engine,
                "tcp_domain": cfg.tcp_domain,
                "min_cups": cfg.min_cups,
            },
        )
    )

    checked: CheckedCandidates | None = None
    if cands.count:
        tree = cKDTree(pts.points)
        rot = orients.rotations[cands.orientation]
        pos = grid.centers(cands.cell)
        centers = cup_centers(rot, pos, gripper.cup_positions)
        checked = check_normals(
            cands,
            centers,
            rot[:, :, 2],
            tree,
            pts.normals,
            cfg.contact_tolerance,
            cfg.normal_tol_deg,
            cfg.min_cups,
            cfg.normal_check == "relax",
        )
        art["checked"] = checked
        trace.append(
            StageTrace(
                "normal check",
                cands.count,
                checked.candidates.count,
                clock.lap(),
                "candidates",
                {
                    "dropped_no_contact": checked.dropped_no_contact,
                    "dropped_normal": checked.dropped_normal,
                    "relaxed": checked.relaxed,
                    "contact_tol_mm": cfg.contact_tolerance * 1000,
                    "normal_tol_deg": cfg.normal_tol_deg,
                    "mode": cfg.normal_check,
                },
            )
        )

    clusters = _cluster_stage(pts, scene, cfg, trace, clock, art)

    if checked is not None and checked.candidates.count:
        ranked = _rank_multi(
            checked, orients, grid, gripper, pts, clusters, scene, cfg, trace, clock
        )
        return finish(ranked, "")

    reason = _why_no_multi(trace, grid, orients, cands, checked, cfg, largest)
    return _finish_single(
        pts,
        gripper,
        cfg,
        tcp_pose,
        trajectory_cost,
        clusters,
        scene,
        trace,
        clock,
        art,
        finish,
        reason,
    )


def _cluster_stage(
    pts: AffordablePoints,
    scene: Scene,
    cfg: PlannerConfig,
    trace: list[StageTrace],
    clock: _Clock,
    art: dict[str, Any],
) -> Clusters:
    """Stage 8a, traced: the object clusters the ranking (or the fallback's scores) needs."""
    clusters = cluster_points(pts, scene.depth, cfg)
    art["clusters"] = clusters
    trace.append(
        StageTrace(
            "clustering",
            pts.count,
            clusters.count,
            clock.lap(),
            "points -> clusters",
            {"method": cfg.clustering, "noise_points": int(clusters.size[0])},
        )
    )
    return clusters


def _finish_single(
    pts: AffordablePoints,
    gripper: Gripper,
    cfg: PlannerConfig,
    tcp_pose: tuple[np.ndarray, np.ndarray] | None,
    trajectory_cost: TrajectoryCost | None,
    clusters: Clusters,
    scene: Scene,
    trace: list[StageTrace],
    clock: _Clock,
    art: dict[str, Any],
    finish: Any,
    reason: str,
) -> PlanResult:
    """The single-cup fallback (Stage 9) and its ranked list."""
    single = _fallback(pts, gripper, cfg, tcp_pose, trajectory_cost)
    art["single"] = single
    if single is None:
        trace.append(
            StageTrace(
                "fallback",
                0,
                0,
                clock.lap(),
                "single-cup poses",
                {"reason": "no affordable point has a surface normal"},
            )
        )
        return finish(None, reason + "; no single-cup fallback: no point has a surface normal")
    n = gripper.n_cups
    active = np.zeros((single.cup.size, n), dtype=bool)
    active[np.arange(single.cup.size), single.cup] = True
    centers = cup_centers(single.rotations, single.positions, gripper.cup_positions)
    n_obj, scores = evaluate(centers, active, clusters, scene.K)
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
    )
    goal_px = pts.pixels[single.goal]
    trace.append(
        StageTrace(
            "fallback",
            pts.count,
            ranked.count,
            clock.lap(),
            "single-cup poses",
            {
                "goal_pixel_row_col": goal_px.tolist(),
                "goal_affordance": float(pts.affordance[single.goal]),
                "best_cup": int(single.cup[0]),
                "best_cost": float(single.cost[0]),
            },
        )
    )
    return finish(ranked, reason)


def _rank_multi(
    checked: CheckedCandidates,
    orients: Orientations,
    grid: VoxelGrid,
    gripper: Gripper,
    pts: AffordablePoints,
    clusters: Clusters,
    scene: Scene,
    cfg: PlannerConfig,
    trace: list[StageTrace],
    clock: _Clock,
) -> RankedCandidates:
    c = checked.candidates
    rot = orients.rotations[c.orientation]
    pos = grid.centers(c.cell)
    centers = cup_centers(rot, pos, gripper.cup_positions)
    active = ((c.mask[:, None] >> np.arange(gripper.n_cups)) & 1).astype(bool)
    n_obj, scores = evaluate(centers, active, clusters, scene.K)
    # Mean contact normal over the active cups, for the tie-break "square to the surface".
    normals = np.where(active[..., None], pts.normals[np.maximum(checked.contact, 0)], 0.0)
    err = angle_between_deg(rot[:, :, 2], -normals.sum(axis=1))
    order = sort_order(n_obj, scores.sum(axis=1), err, cfg.score_tie_tol)
    folded = 0
    if cfg.nms:
        kept = suppress(order, pos, rot, cfg.nms_distance, cfg.nms_angle)
        folded = order.size - kept.size
        order = kept
    angles = np.degrees(np.stack([orients.phi, orients.theta, orients.gamma], axis=1))[
        c.orientation
    ]
    ranked = RankedCandidates(
        pos[order],
        rot[order],
        centers[order],
        active[order],
        n_obj[order],
        scores[order],
        err[order],
        angles[order],
        "multi",
    )
    by_nobj = {int(k): int(v) for k, v in zip(*np.unique(n_obj, return_counts=True), strict=True)}
    trace.append(
        StageTrace(
            "ranking",
            c.count,
            ranked.count,
            clock.lap(),
            "candidates",
            {
                "by_n_objects": by_nobj,
                "nms_folded": folded,
                "nms": cfg.nms,
                "best_J": float(ranked.scores[0].sum()) if ranked.count else None,
            },
        )
    )
    return ranked


def _why_no_multi(
    trace: list[StageTrace],
    grid: VoxelGrid,
    orients: Orientations,
    cands: Candidates,
    checked: CheckedCandidates | None,
    cfg: PlannerConfig,
    largest: int,
) -> str:
    if grid.n_occupied == 0:
        return (
            f"no voxel cell holds more than {cfg.min_points_per_voxel} affordable points "
            f"(the fullest holds {largest}); lower min_points_per_voxel or raise voxel_size"
        )
    if orients.count == 0:
        return (
            f"no affordable point has a normal within theta_max = {cfg.theta_max_deg:g} deg "
            f"of the camera axis ({orients.n_points_out_of_range} points are steeper)"
        )
    if cands.count == 0:
        return (
            f"no gripper pose puts {cfg.min_cups} or more cups on occupied cells: the "
            f"{grid.n_occupied} occupied cells do not span the cup spacing at any of the "
            f"{orients.count} orientations"
        )
    assert checked is not None
    return (
        f"all {cands.count} kernel hits failed the normal check: "
        f"{checked.dropped_no_contact} had a cup with no affordable point within "
        f"{cfg.contact_tolerance * 1000:.1f} mm, {checked.dropped_normal} a cup whose normal "
        f"is more than {cfg.normal_tol_deg:g} deg off the approach"
    )


def _fallback(
    pts: AffordablePoints,
    gripper: Gripper,
    cfg: PlannerConfig,
    tcp_pose: tuple[np.ndarray, np.ndarray] | None,
    trajectory_cost: TrajectoryCost | None,
) -> SingleCupCandidates | None:
    if trajectory_cost is None:
        p0, r0 = tcp_pose if tcp_pose is not None else (np.zeros(3), np.eye(3))
        trajectory_cost = pose_distance_cost(
            np.asarray(p0, float), np.asarray(r0, float), cfg.fallback_rotation_weight
        )
    return single_cup(
        pts.points,
        pts.normals,
        pts.affordance,
        gripper.cup_positions,
        cfg.angle_step_deg,
        trajectory_cost,
    )


__all__ = ["PlanArtifacts", "plan"]
