"""Why a plan found no multiple-cup grasp: the stage that left no candidate, in words that say
what to change (the trace's reason when the plan falls back to a single cup)."""

from __future__ import annotations

from planner.config import PlannerConfig
from planner.stages.engines import Candidates
from planner.stages.normal_check import CheckedCandidates
from planner.stages.orientations import Orientations
from planner.stages.voxel_grid import VoxelGrid


def why_no_multi(
    grid: VoxelGrid,
    orients: Orientations,
    cands: Candidates,
    checked: CheckedCandidates | None,
    cfg: PlannerConfig,
    largest: int,
) -> str:
    """The first stage that left no multiple-cup candidate, and what to change: no occupied
    cell, no orientation, no kernel hit, or every hit failing the normal check (with how many
    failed for lack of a contact and how many by the normal). ``largest``: points in the
    fullest cell."""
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
