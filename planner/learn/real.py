"""The learned map against Suction FCN's on the real scene (no truth there; see
:mod:`planner.learn.evaluate`): top-50 agreement, a precision/recall curve against the FCN map
thresholded at 0.5, and whether planned grasps' active cups land where Suction FCN says yes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.learn.topk import top_points
from planner.result import Grasp
from planner.scene import Scene

FCN_THRESHOLD = 0.5


@dataclass(frozen=True)
class RealSceneAgreement:
    """The learned map against the Suction FCN map on a real scene.

    Attributes:
        top50_in_fcn: share of the learned map's top-50 points (after NMS) where the FCN map
            is at least 0.5.
        fcn_top50_in_fcn: the same share for the FCN map's own top-50 (a ceiling, 1 unless
            NMS ran out of such points).
        thresholds, precision, recall: (T,) the PR curve of the learned map against the FCN
            map thresholded at 0.5, over pixels with a reading.
        pr_ap: area under that curve (step integration over recall).
        fcn_positive: share of pixels with a reading where the FCN map is at least 0.5.
    """

    top50_in_fcn: float
    fcn_top50_in_fcn: float
    thresholds: tuple[float, ...]
    precision: tuple[float, ...]
    recall: tuple[float, ...]
    pr_ap: float
    fcn_positive: float


def real_scene_agreement(
    scene: Scene, learned: np.ndarray, cup_radius: float = 0.01
) -> RealSceneAgreement:
    """Compare ``learned`` (H, W) with ``scene.affordance`` (the Suction FCN map)."""
    fcn = scene.affordance
    valid = scene.depth > 0
    pos = (fcn >= FCN_THRESHOLD) & valid
    share = []
    for m in (learned, fcn):
        pts = top_points(m, scene.depth, scene.K, 50, cup_radius=cup_radius)
        share.append(float(np.sum(pos[pts.rows, pts.cols])) / 50)
    scores = learned[valid]
    labels = pos[valid]
    thresholds = tuple(float(t) for t in np.round(np.arange(0.05, 1.0, 0.05), 2))
    precision, recall = [], []
    for t in thresholds:
        pred = scores >= t
        tp = float(np.sum(pred & labels))
        precision.append(tp / max(float(pred.sum()), 1.0) if pred.any() else 1.0)
        recall.append(tp / max(float(labels.sum()), 1.0))
    order = np.argsort(-scores, kind="stable")
    hits = labels[order]
    tp_c = np.cumsum(hits)
    prec_c = tp_c / np.arange(1, len(hits) + 1)
    pr_ap = float(np.sum(prec_c[hits]) / max(int(hits.sum()), 1))
    return RealSceneAgreement(
        share[0],
        share[1],
        thresholds,
        tuple(precision),
        tuple(recall),
        pr_ap,
        float(labels.mean()) if labels.size else math.nan,
    )


def suction_fcn_foreground(folder: str | Path) -> np.ndarray:
    """(H, W) bool: the objects of a Suction FCN folder by background subtraction, the rule of
    the FCN map's own post-processing (:func:`planner.sources.files.suction_fcn_postprocess`):
    colour changed by more than 0.3 in some channel, or depth more than 2 cm from the empty
    tote's."""
    from planner.sources.files import read_png

    root = Path(folder)
    color = read_png(root / "test-image.color.png") / 255.0
    bg_color = read_png(root / "test-background.color.png") / 255.0
    depth = read_png(root / "test-image.depth.png") / 10000.0
    bg_depth = read_png(root / "test-background.depth.png") / 10000.0
    fg_color = ~np.all(np.abs(color - bg_color) < 0.3, axis=2)
    fg_depth = (bg_depth != 0) & (np.abs(depth - bg_depth) > 0.02)
    return np.asarray(fg_color | fg_depth)


@dataclass(frozen=True)
class GraspAgreement:
    """The planner's best grasp on a real scene with one map: its kind, how many cups are on,
    and how many of those lie where the FCN map is at least 0.5; and among all its grasps
    (``grasps`` of them, best first), the rank (1 = the best) of the first whose active cups
    all lie there, 0 when none does."""

    map: str
    gripper: str
    kind: str
    active: int
    active_in_fcn: int
    grasps: int = 0
    first_all_in_fcn: int = 0


def grasp_in_fcn(
    scene: Scene, affordance: np.ndarray, gripper_name: str, map_name: str
) -> GraspAgreement:
    """Plan on ``scene`` with ``affordance`` and check the active cups against the FCN map."""
    from planner.config import PlannerConfig
    from planner.geometry.camera import project
    from planner.gripper import Gripper
    from planner.pipeline.run import plan

    gripper = Gripper.load(gripper_name)
    result = plan(scene.with_affordance(affordance), gripper, PlannerConfig())
    grasps = result.grasps
    if not grasps:
        return GraspAgreement(map_name, gripper.name, "none", 0, 0)
    h, w = scene.shape

    def inside(g: Grasp) -> int:
        uv = np.rint(project(g.cup_centers[g.active_cups], scene.K)).astype(int)
        return sum(
            1
            for u, v in uv
            if 0 <= v < h and 0 <= u < w and scene.affordance[v, u] >= FCN_THRESHOLD
        )

    counts = [inside(g) for g in grasps]
    first = next(
        (
            k + 1
            for k, (g, n) in enumerate(zip(grasps, counts, strict=True))
            if n == len(g.active_cups)
        ),
        0,
    )
    best = grasps[0]
    return GraspAgreement(
        map_name, gripper.name, best.kind, len(best.active_cups), counts[0], len(grasps), first
    )


def multi_grasp_rate(
    scenes: list[Scene], maps: list[np.ndarray], gripper_name: str = "four_cup"
) -> float:
    """Share of ``scenes`` where the planner, given the matching map of ``maps`` ((H, W)
    each), finds a multiple-cup grasp with the gripper ``gripper_name``."""
    from planner.config import PlannerConfig
    from planner.gripper import Gripper
    from planner.pipeline.run import plan

    gripper = Gripper.load(gripper_name)
    found = 0
    for s, m in zip(scenes, maps, strict=True):
        r = plan(s.with_affordance(m), gripper, PlannerConfig())
        found += r.best is not None and r.best.kind == "multi"
    return found / max(len(scenes), 1)
