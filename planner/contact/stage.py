"""Stage 8c (beyond the paper): will every active cup really seal, and can the gripper get there?

The normal check compares one smoothed image normal per cup with an approach on a 10-degree
lattice, and the TCP sits at a voxel centre. This stage looks at the observed surface under each
active cup instead: every valid depth pixel counts, not only the affordable ones, so that a lip
over an edge, a void or a neighbouring object shows.

For each active cup, a fixed pattern of sample points on its disc (centre and rings in the plane
square to the approach) is projected into the depth image and each sample's pixel back-projected:
the observed surface along the line of sight through that part of the disc. The depth image is
its own spatial index here: a KD-tree over all of a 640 x 480 image's points costs about 75 ms
to build, the per-sample pixel look-ups a few microseconds per cup. From those points:

* a **plane** (robust least squares: inliers near the median height, refitted) gives the cup's
  surface normal, its **tilt** against the approach and its **roughness** (RMS off the plane);
* **lip coverage**: the rim is cut into angular sectors; a sector is covered when both its lip
  samples (0.9 r and r) show surface within ``lip_tolerance`` of the plane and not on another
  cluster (the judge fails a lip only when nothing lies within r +- 1 mm: the sample at r keeps
  a millimetre of margin against a face's edge seen a pixel off);
* the cup's **object**: the majority cluster label on the plane under the disc (n_obj counts
  these); samples of a second cluster on the plane mean the disc spans two objects.

The approach is refined continuously: the gripper is turned, about the mean of its good cups,
by the smallest rotation (which keeps the yaw) that takes the approach onto the reversed mean of
the good cups' fitted normals; this is done ``REFINE_PASSES`` times, refitting at the new pose.
At the final pose each cup's lip contact height (where its lip first touches its plane) is
taken along the approach; the cups whose heights fit in one window of the gripper's stroke are
kept (a rigid gripper brings them all into contact by compressing the higher cups' bellows), the
TCP plane is set at the highest kept contact, and each kept cup's **cylinder** (radius r + margin
from its contact up along -approach) must hold no observed point above the contact.

Each cup's disc is sampled at its own surface (its bellows travel below the TCP plane), since a
disc sampled in the TCP plane above a lower surface sees it through slanted camera rays.

A failing cup is switched off while ``min_cups`` remain, else its candidate is removed. Each
surviving cup gets a seal estimate in [0, 1]: the seal judge's score (SuctionNet-1Billion's
manner, :mod:`planner.geometry.seal`) of the lip deformation and lip-plane residual that a quadratic
fit of the observed surface asks for, so that curvature counts as well as tilt; coverage, the
second object, roughness, stroke and the cylinder are pass-or-fail.

The stage runs after the ranking stage on its ranked list (:func:`contact_multi`): candidates
are examined in chunks, each object set taking turns in proportion to its pass rate, until
``contact_keep`` survive; the survivors are ranked again with n_obj from the clusters under
their discs. The single-cup fallback's goal is checked the same way (:func:`contact_fallback`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.compute.short_axes import take_rows
from planner.config import PlannerConfig
from planner.contact.check import ContactResult
from planner.contact.order import INTERLEAVE_ROWS, check_in_order, interleaved_order
from planner.contact.seams import merge_split_surfaces
from planner.contact.surface import ContactParams, ContactView, observe
from planner.gripper import Gripper
from planner.result import RankedCandidates
from planner.stages.clustering import Clusters
from planner.stages.orientations import direction_angles, rotation
from planner.stages.ranking import evaluate, sort_order, suppress

__all__ = [
    "SEAL_WEIGHT_POWER",
    "MultiContact",
    "contact_multi",
    "params_from",
    "rotation_angles_deg",
]

SEAL_WEIGHT_POWER = 4
"""The survivors are ranked on J times (mean seal estimate) to this power. The seal estimate
is exp(-(d / 4.22 mm)^2) of the lip's deformation d; the fourth power halves that scale, so a
few degrees of tilt outweigh J's geometric terms. On fresh fruit bins (seeds 10500-10507,
four_cup) the first power left a median true tilt of 4.3 deg and one grasp that did not
seal; the fourth gave 3.7 deg and every grasp sealing."""


def params_from(config: PlannerConfig, gripper: Gripper, min_cups: int) -> ContactParams:
    """The stage's thresholds from the planner config and the gripper (its stroke, or the
    8 mm of a typical 20 mm bellows cup for a gripper that names none)."""
    # The config names the lip thresholds contact_<name>, the cylinder's cylinder_<name>.
    lip = ("sectors", "min_coverage", "max_tilt_deg", "max_roughness", "min_seal")
    return ContactParams(
        cup_radius=gripper.cup_radius,
        stroke=float(getattr(gripper, "stroke", 0.008)),
        cylinder_height=config.cylinder_height,
        cylinder_margin=config.cylinder_margin,
        min_cups=min_cups,
        theta_max_deg=config.theta_max_deg,
        **{name: getattr(config, f"contact_{name}") for name in lip},
    )


def rotation_angles_deg(rotations: np.ndarray) -> np.ndarray:
    """(C, 3, 3) R -> (C, 3) (phi, theta, gamma) degrees with R = Rz(phi) Ry(theta) Rz(gamma)."""
    phi, theta = direction_angles(rotations[:, :, 2])
    base = rotation(phi, theta, np.zeros_like(phi))
    m = np.matmul(base.transpose(0, 2, 1), rotations)
    gamma = np.mod(np.arctan2(m[:, 1, 0], m[:, 0, 0]), 2 * math.pi)
    return np.degrees(np.stack([phi, theta, gamma], axis=1))


@dataclass(frozen=True)
class MultiContact:
    """The contact stage's answer for multiple-cup candidates.

    Attributes:
        ranked: the survivors re-ranked with their refined poses and disc-based n_obj.
        contact: the per-cup estimates, row for row with ``ranked``.
        detail: the trace detail (removal reasons, counts, parameters).
        reason: why no candidate survived (empty when some did).
    """

    ranked: RankedCandidates
    contact: ContactResult
    detail: dict[str, Any]
    reason: str


def contact_multi(
    ranked: RankedCandidates,
    clusters: Clusters,
    depth: np.ndarray,
    K: np.ndarray,
    gripper: Gripper,
    config: PlannerConfig,
    total: int | None = None,
) -> MultiContact:
    """Refine and check the ranked multiple-cup candidates, then rank the survivors again.

    ``ranked`` may hold only the best :func:`rows_reached` rows of a longer list of ``total``
    rows (default: ``ranked.count``): the stage never reaches the others, and the answer is
    the same.

    The candidates are examined in ranked order, each object combination in turn
    (:func:`interleaved_order`), until ``contact_keep`` survive or ``contact_max_candidates``
    were examined. The survivors are scored with the clusters really under their discs (so
    n_obj counts objects, not centre pixels) and sorted as the ranking stage sorts, but on J
    times the active cups' mean seal estimate to :data:`SEAL_WEIGHT_POWER`, a tie going to the
    candidate ranked better before; with ``nms`` duplicates are folded again, since refined
    poses of neighbouring lattice samples often coincide.
    """
    view = ContactView(depth, K, clusters.labels)
    params = params_from(config, gripper, config.min_cups)
    head = min(ranked.count, INTERLEAVE_ROWS)
    _, centre_labels = observe(ranked.cup_centers[:head], view)
    order, sets, within = interleaved_order(centre_labels, ranked.active[:head], ranked.count)
    res = check_in_order(
        ranked.rotations,
        ranked.positions,
        ranked.active,
        order,
        gripper.cup_positions,
        view,
        params,
        config.contact_keep,
        config.contact_max_candidates,
        sets,
        within,
    )
    held = merge_split_surfaces(res, view, params)
    res = replace(res, label=held)
    n_obj, scores = evaluate(res.centers, res.active, clusters, K, held)
    n_on = np.maximum(res.active.sum(axis=1), 1)
    err = np.where(res.active, res.tilt_deg, 0.0).sum(axis=1) / n_on
    # Ties in J go to the better place in the ranking stage's order (which broke them by the
    # lattice approach's squareness): after refinement every tilt is near zero, and breaking
    # ties on its noise would make the best grasp jump across the bin.
    # J is weighted by the cups' mean seal estimate (to SEAL_WEIGHT_POWER): between grasps of
    # as many objects, the one whose cups really seal better (squarer, on flatter surface)
    # comes first; the paper's J alone ranks a pair of fruits held off their tops like one
    # held on them.
    seal = np.where(res.active, res.seal, 0.0).sum(axis=1) / n_on
    final = sort_order(
        n_obj,
        scores.sum(axis=1) * seal**SEAL_WEIGHT_POWER,
        res.source.astype(float),
        config.score_tie_tol,
    )
    folded = 0
    if config.nms:
        kept = suppress(final, res.positions, res.rotations, config.nms_distance, config.nms_angle)
        folded = final.size - kept.size
        final = kept
    res = res.take(final)
    out = replace(
        ranked,
        positions=res.positions,
        rotations=res.rotations,
        cup_centers=res.centers,
        active=res.active,
        n_objects=take_rows(n_obj, final),
        scores=take_rows(scores, final),
        approach_error_deg=take_rows(err, final),
        angles_deg=rotation_angles_deg(res.rotations),
    )
    on = res.active
    detail: dict[str, Any] = {
        "removed": res.removed,
        "cups_switched_off": res.switched_off,
        "approach_clamped_to_cone": res.clamped,
        "examined": res.processed,
        "not_examined": (ranked.count if total is None else total) - res.processed,
        "nms_folded": folded,
        "median_tilt_deg": float(np.median(res.tilt_deg[on])) if on.any() else None,
        "median_seal": float(np.median(res.seal[on])) if on.any() else None,
        "stroke_mm": params.stroke * 1000,
        "sectors": params.sectors,
        "min_coverage": params.min_coverage,
        "max_tilt_deg": params.max_tilt_deg,
    }
    reason = ""
    if out.count == 0:
        why = ", ".join(f"{v} {k}" for k, v in res.removed.items()) or "none examined"
        reason = (
            f"all {res.processed} multiple-cup candidates examined failed the contact stage ({why})"
        )
    return MultiContact(out, res, detail, reason)
