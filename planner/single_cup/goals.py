"""Stage 9's goal: the best affordable point whose single cup, refined onto its fitted plane, seals
and has a clear cylinder (checked by the contact stage's model, :mod:`planner.contact.stage`)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from planner.compute.short_axes import lengths
from planner.config import PlannerConfig
from planner.contact.check import ContactResult, check_contacts, merge
from planner.contact.stage import params_from
from planner.contact.surface import ContactParams, ContactView
from planner.gripper import Gripper
from planner.result import RankedCandidates
from planner.single_cup.poses import within_cone
from planner.stages.orientations import direction_angles, rotation
from planner.stages.points import AffordablePoints

FALLBACK_CYLINDER_DETAIL = 3
"""The fallback's cylinder is sampled this many times as densely (see ContactParams)."""

FALLBACK_BATCH = 4
"""Fallback goals checked at a time."""


def fallback_goals(
    points: np.ndarray, normals: np.ndarray, affordance: np.ndarray, spacing: float, limit: int
) -> np.ndarray:
    """Goal points for the single-cup fallback, best first: (G,) indices into the (N, 3)
    ``points``, highest ``affordance`` (N,) first (ties: the earlier point, as the fallback
    itself chooses), at most one per cube of ``spacing`` metres, only points with a normal."""
    known = np.flatnonzero(lengths(normals) > 0.5)
    if known.size == 0:
        return np.zeros(0, np.int64)
    ranked = known[np.argsort(-affordance[known], kind="stable")]
    cells = np.floor(points[ranked] / spacing).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return ranked[np.sort(first)[:limit]]


def check_goals(
    points: np.ndarray, normals: np.ndarray, view: ContactView, params: ContactParams
) -> ContactResult:
    """One cup on each of G goal points (G, 3), approached along -normal (G, 3): refined and
    checked as single-cup candidates (min_cups 1). The survivors' ``rotations[:, :, 2]`` is the
    refined approach and ``centers[:, 0]`` the cup centre at the contact."""
    phi, theta = direction_angles(-normals)
    rot = rotation(phi, theta, np.zeros_like(phi))
    return check_contacts(
        rot,
        np.asarray(points, np.float64),
        np.ones((len(points), 1), bool),
        np.zeros((1, 3)),
        view,
        replace(params, min_cups=1, cylinder_detail=FALLBACK_CYLINDER_DETAIL),
    )


def contact_fallback(
    points: AffordablePoints,
    depth: np.ndarray,
    K: np.ndarray,
    labels: np.ndarray,
    gripper: Gripper,
    config: PlannerConfig,
    max_goals: int = 64,
) -> tuple[int | None, ContactResult, dict[str, Any]]:
    """The single-cup fallback's goal, checked: the best affordable point (highest affordance)
    whose cup, refined onto the fitted plane, seals and has a clear cylinder, trying up to
    ``max_goals`` spots at least a cup radius apart. Returns the goal's index among
    ``points`` (None when none passes), its one-row result (refined approach in
    ``rotations[0][:, 2]``, the cup centre at the contact in ``centers[0, 0]``) and the trace
    detail."""
    view = ContactView(depth, K, labels)
    params = params_from(config, gripper, 1)
    # A goal whose disc reaches past the image border cannot show a covered lip: skip those
    # (with a uniform map they would otherwise be the first in pixel order).
    h, w = depth.shape
    z = np.maximum(points.points[:, 2], 1e-6)
    reach = gripper.cup_radius * max(K[0, 0], K[1, 1]) / z + 1.0
    rows, cols = points.pixels[:, 0], points.pixels[:, 1]
    inside = (rows >= reach) & (rows < h - reach) & (cols >= reach) & (cols < w - reach)
    inside &= within_cone(points.normals, config.theta_max_deg)
    goals = fallback_goals(
        points.points,
        np.where(inside[:, None], points.normals, 0.0),
        points.affordance,
        gripper.cup_radius,
        max_goals,
    )
    # In batches, best first: the first goal usually passes, and the fallback's cylinder is
    # sampled three times as densely as a multiple-cup candidate's.
    parts: list[ContactResult] = []
    tried = 0
    while tried < goals.size and not (parts and parts[-1].count):
        rows = np.arange(tried, min(tried + FALLBACK_BATCH, goals.size))
        part = check_goals(points.points[goals[rows]], points.normals[goals[rows]], view, params)
        parts.append(replace(part, source=rows[part.source]))
        tried = int(rows[-1]) + 1
    res = merge(parts, 1, tried)
    detail: dict[str, Any] = {
        "goals_tried": tried,
        "removed": res.removed,
        "first_goal_passed": bool(res.count and res.source[0] == 0),
        "approach_clamped_to_cone": res.clamped,
    }
    if res.count == 0:
        return None, res, detail
    first = res.take(np.array([0]))
    detail["goal_affordance"] = float(points.affordance[goals[res.source[0]]])
    detail["seal"] = float(first.seal[0, 0])
    detail["tilt_deg"] = float(first.tilt_deg[0, 0])
    return int(goals[res.source[0]]), first, detail


def single_rows(goal: ContactResult, ranked: RankedCandidates) -> ContactResult:
    """The checked goal's estimates laid out row for row with the fallback's ranked list (one
    pose per cup and yaw, each with only that cup on)."""
    k, n = ranked.active.shape
    per_cup = ranked.active.astype(np.float64)
    return ContactResult(
        np.zeros(k, np.int64),
        ranked.rotations,
        ranked.positions,
        ranked.cup_centers,
        ranked.active,
        per_cup * goal.seal[0, 0],
        np.zeros((k, n), np.int8),
        ranked.active.astype(np.int64) * goal.label[0, 0],
        per_cup * goal.tilt_deg[0, 0],
        np.zeros((k, n)),
        goal.processed,
        goal.removed,
        goal.switched_off,
        goal.clamped,
    )


def goal_points(points: AffordablePoints, goal: int, checked: ContactResult) -> AffordablePoints:
    """The checked goal as the fallback's only point: the cup centre at its contact, the
    normal the reversed refined approach (pixel and affordance those of point ``goal``)."""
    return AffordablePoints(
        points=checked.centers[0, 0][None],
        normals=-checked.rotations[0][:, 2][None],
        pixels=points.pixels[[goal]],
        affordance=points.affordance[[goal]],
        mask=points.mask,
    )
