"""Top-k precision of affordance maps on generated bins, in the manner of SuctionNet-1Billion
(see :mod:`planner.learn.evaluate`): suction points after non-maximum suppression, judged by
the seal judge on the scene's true meshes; the normal-variance baseline map.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from planner.affordance.analytic import analytic_affordance
from planner.affordance.learned import AffordanceModel, get_model
from planner.geometry.camera import backproject, image_normals
from planner.geometry.seal import window_px
from planner.scene import Scene

K_VALUES = (1, 10, 50)
MAP_NAMES = ("learned", "learned_floor", "analytic", "normal_variance", "analytic_object_mask")
"""``learned``: the learned map on the depth alone; ``learned_floor``, ``analytic`` and
``normal_variance``: each map without the support plane (the tote floor) that
:func:`planner.affordance.background.support_mask` finds from the depth and the camera pose, as
``--affordance`` gives them to the planner; ``analytic_object_mask``: the analytic estimate
within the TRUE object mask, a reference for a cell that knows its objects (an empty-tote
background image comes close), not a map a depth camera gives."""


def normal_variance_affordance(
    depth: np.ndarray, K: np.ndarray, cup_radius: float = 0.01, mask: np.ndarray | None = None
) -> np.ndarray:
    """The normal-variance baseline, (H, W) float32 in [0, 1]: one minus the mean (over the
    three components) local standard deviation of image-space normals in a window of the
    cup's footprint at the median depth, divided by its largest value; 0 without a reading or
    outside ``mask`` (H, W) bool."""
    valid = depth > 0
    out = np.zeros(depth.shape, dtype=np.float32)
    if not valid.any():
        return out
    n = image_normals(depth, K, sigma_px=1.0)
    size = int(2 * np.median(window_px(cup_radius, K, depth)[valid]) + 1)
    std = np.zeros(depth.shape)
    for c in range(3):
        m = ndimage.uniform_filter(n[..., c], size, mode="nearest")
        sq = ndimage.uniform_filter(n[..., c] ** 2, size, mode="nearest")
        std += np.sqrt(np.maximum(sq - m * m, 0.0)) / 3
    keep = valid if mask is None else valid & mask
    peak = float(std[keep].max()) if keep.any() else 0.0
    score = 1.0 - std / peak if peak > 0 else np.ones_like(std)
    out[keep] = score[keep]
    return out


@dataclass(frozen=True)
class SuctionPoints:
    """Top suction points of a map after NMS, best first: rows, cols (N,) int pixels, scores
    (N,), points (N, 3) and approaches (N, 3) unit, camera frame, metres."""

    rows: np.ndarray
    cols: np.ndarray
    scores: np.ndarray
    points: np.ndarray
    approaches: np.ndarray


def top_points(
    affordance: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    k: int = 50,
    nms_m: float = 0.02,
    cup_radius: float = 0.01,
) -> SuctionPoints:
    """The ``k`` best pixels of ``affordance`` (H, W) with a reading in ``depth`` (H, W) metres,
    greedy non-maximum suppression: a point closer than ``nms_m`` metres (3D) to a better one
    is dropped. Approaches are the measured normals reversed, the normals smoothed at a third
    of the cup's footprint (as the analytic estimate does)."""
    valid = (depth > 0) & (affordance > 0)
    flat = np.flatnonzero(valid)
    rows_out: list[int] = []
    cols_out: list[int] = []
    chosen = np.zeros((0, 3))
    if flat.size:
        order = flat[np.argsort(-affordance.reshape(-1)[flat], kind="stable")]
        w = depth.shape[1]
        for start in range(0, order.size, 4096):
            if len(rows_out) >= k:
                break
            idx = order[start : start + 4096]
            r, c = idx // w, idx % w
            pts = backproject(r.astype(float), c.astype(float), depth[r, c].astype(float), K)
            for j in range(len(idx)):
                if len(rows_out) >= k:
                    break
                if len(chosen) and np.min(np.linalg.norm(chosen - pts[j], axis=1)) < nms_m:
                    continue
                rows_out.append(int(r[j]))
                cols_out.append(int(c[j]))
                chosen = np.vstack([chosen, pts[j]])
    rr = np.asarray(rows_out, dtype=np.int64)
    cc = np.asarray(cols_out, dtype=np.int64)
    if rr.size:
        r_med = float(np.median(window_px(cup_radius, K, depth)[depth > 0]))
        normals = image_normals(depth, K, sigma_px=max(1.0, r_med / 3))[rr, cc]
        ok = np.linalg.norm(normals, axis=1) > 0
        normals[~ok] = (0.0, 0.0, -1.0)
        approaches = -normals / np.linalg.norm(normals, axis=1, keepdims=True)
    else:
        approaches = np.zeros((0, 3))
    return SuctionPoints(rr, cc, affordance[rr, cc].astype(np.float64), chosen, approaches)


def precision_at(sealed: np.ndarray, k: int) -> float:
    """Share of the first k points that seal; missing points (fewer than k) count as not."""
    return float(np.sum(sealed[:k])) / k


def average_precision(sealed: np.ndarray, k_max: int = 50) -> float:
    """SuctionNet's AP: the mean of precision@k over k = 1 .. k_max."""
    return float(np.mean([precision_at(sealed, k) for k in range(1, k_max + 1)]))


@dataclass(frozen=True)
class SceneTopK:
    """One map on one scene: precision@1, @10, @50, AP and how many points it offered."""

    scene: str
    set: str
    map: str
    p1: float
    p10: float
    p50: float
    ap: float
    points: int


def judge_points(scene: Scene, pts: SuctionPoints, cup_radius: float) -> np.ndarray:
    """(N,) bool: which points seal under the seal judge on the scene's true meshes."""
    from planner.sim.seal_judge import SealJudge

    if len(pts.rows) == 0:
        return np.zeros(0, dtype=bool)
    seals = SealJudge.from_scene(scene).cups(pts.points, pts.approaches, cup_radius)
    return np.array([s.sealed for s in seals], dtype=bool)


def scene_maps(
    scene: Scene, model: AffordanceModel | str | Path | None = None, cup_radius: float = 0.01
) -> dict[str, np.ndarray]:
    """The maps of a scene (``MAP_NAMES``). Every depth-only map gets what the planner's
    ``--affordance`` gives it, the depth and the camera pose (so the floor rule); the true
    object mask, when the scene's truth has one, only the labelled reference row."""
    from planner.affordance.background import support_mask

    learned = get_model(model).predict(scene.depth, scene.K, scene.color)
    keep = ~support_mask(scene.depth, scene.K, scene.T_world_camera)
    maps = {
        "learned": learned,
        "learned_floor": np.where(keep, learned, 0.0).astype(np.float32),
        "analytic": analytic_affordance(scene.depth, scene.K, cup_radius, mask=keep),
        "normal_variance": normal_variance_affordance(scene.depth, scene.K, cup_radius, keep),
    }
    ids = scene.truth.get("object_id")
    if ids is not None:
        objects = np.asarray(ids) > 0
        maps["analytic_object_mask"] = analytic_affordance(
            scene.depth, scene.K, cup_radius, mask=objects
        )
    return maps


def evaluate_topk(
    scenes: list[Scene],
    model: AffordanceModel | str | Path | None = None,
    cup_radius: float = 0.01,
    maps: tuple[str, ...] = MAP_NAMES,
    progress: bool = False,
) -> list[SceneTopK]:
    """Top-k precision and AP of each map on each generated scene (with truth meshes)."""
    from tqdm import tqdm

    rows = []
    for s in tqdm(scenes, desc="affordance eval", unit="scene", disable=not progress):
        all_maps = scene_maps(s, model, cup_radius)
        for name in (m for m in maps if m in all_maps):
            pts = top_points(all_maps[name], s.depth, s.K, max(K_VALUES), cup_radius=cup_radius)
            sealed = judge_points(s, pts, cup_radius)
            rows.append(
                SceneTopK(
                    s.name,
                    s.name.split("-")[0],
                    name,
                    precision_at(sealed, 1),
                    precision_at(sealed, 10),
                    precision_at(sealed, 50),
                    average_precision(sealed),
                    len(sealed),
                )
            )
    return rows


@dataclass(frozen=True)
class TopKSummary:
    """Mean precision@1/10/50 and AP of one map over the scenes of one object set."""

    set: str
    map: str
    scenes: int
    p1: float
    p10: float
    p50: float
    ap: float


def summarize_topk(rows: list[SceneTopK]) -> list[TopKSummary]:
    """One row per (set, map), sets in name order, maps in ``MAP_NAMES`` order."""
    out = []
    for obj_set in sorted({r.set for r in rows}):
        for name in MAP_NAMES:
            g = [r for r in rows if r.set == obj_set and r.map == name]
            if g:
                out.append(
                    TopKSummary(
                        obj_set,
                        name,
                        len(g),
                        float(np.mean([r.p1 for r in g])),
                        float(np.mean([r.p10 for r in g])),
                        float(np.mean([r.p50 for r in g])),
                        float(np.mean([r.ap for r in g])),
                    )
                )
    return out
