"""Evaluate the planner against ground truth: how close each active cup is to the true
surface, how well the approach matches the true normal, whether each cup seals under the seal
model, and whether n_obj counts the objects really under the cups."""

from __future__ import annotations

import csv
import math
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from planner.config import PlannerConfig
from planner.gripper import Gripper
from planner.pipeline import plan
from planner.points import backproject, project
from planner.result import Grasp, PlanResult
from planner.scene import Scene

SEAL_THRESHOLD = 0.5


@dataclass(frozen=True)
class CupEval:
    """One active cup of a best grasp (errors against the truth, or measurable quantities)."""

    scene: str
    cup: int
    position_error_mm: float
    orientation_error_deg: float
    seals: bool
    affordance: float
    object_id: int


@dataclass(frozen=True)
class SceneEval:
    scene: str
    kind: str
    n_obj: int
    n_obj_true: int
    n_obj_match: bool
    plan_ms: float
    has_truth: bool = True


def evaluate_grasp(scene: Scene, grasp: Grasp) -> tuple[list[CupEval], int]:
    """Per active cup, against the scene's truth (true depth, normals, object ids) when it has
    it, else against what is measured (the map's affordance and the measured normals)."""
    truth = scene.truth
    has_truth = "object_id" in truth and "depth" in truth
    depth = np.asarray(truth["depth"]) if has_truth else scene.depth
    ids = np.asarray(truth["object_id"]) if has_truth else np.zeros(scene.shape, np.int32)
    if has_truth:
        normals = np.asarray(truth["normals"], dtype=np.float64)
    else:
        from planner.points import image_normals

        normals = image_normals(scene.depth, scene.K)
    surface = (depth > 0) & ((ids > 0) if has_truth else (scene.affordance > 0))
    rows, cols = np.nonzero(surface)
    pts = backproject(
        rows.astype(float), cols.astype(float), depth[rows, cols].astype(float), scene.K
    )
    tree = cKDTree(pts) if len(pts) else None
    # Whether a cup seals is the seal model's (ground-truth) call, not the planner's map's.
    seal_map = np.asarray(truth.get("affordance", scene.affordance))
    out = []
    objects = set()
    for i in np.flatnonzero(grasp.active):
        c = grasp.cup_centers[i]
        if tree is None:
            continue
        d, k = tree.query(c)
        r, col = rows[k], cols[k]
        n = normals[r, col]
        ang = (
            math.degrees(math.acos(float(np.clip(-n @ grasp.approach, -1, 1))))
            if np.any(n)
            else 90.0
        )
        u, v = np.rint(project(c[None], scene.K)[0]).astype(int)
        inside = 0 <= v < scene.shape[0] and 0 <= u < scene.shape[1]
        aff = float(seal_map[v, u]) if inside else 0.0
        oid = int(ids[v, u]) if inside else -1
        if oid > 0:
            objects.add(oid)
        out.append(
            CupEval(scene.name, int(i), float(d) * 1000, ang, aff >= SEAL_THRESHOLD, aff, oid)
        )
    return out, len(objects)


def evaluate_scenes(
    scenes: list[Scene], gripper: Gripper, config: PlannerConfig, progress: bool = False
) -> tuple[list[SceneEval], list[CupEval]]:
    it = scenes
    if progress:
        from tqdm import tqdm

        it = tqdm(scenes, desc=f"eval {gripper.name}", unit="scene")
    scene_rows, cup_rows = [], []
    for s in it:
        r: PlanResult = plan(s, gripper, config)
        truth = "object_id" in s.truth and "depth" in s.truth
        if r.best is None:
            scene_rows.append(SceneEval(s.name, "none", 0, 0, False, r.total_ms, truth))
            continue
        cups, n_true = evaluate_grasp(s, r.best)
        cup_rows += cups
        scene_rows.append(
            SceneEval(
                s.name,
                r.best.kind,
                r.best.n_objects,
                n_true,
                r.best.n_objects == n_true,
                r.total_ms,
                truth,
            )
        )
    return scene_rows, cup_rows


def summarize(label: str, scenes: list[SceneEval], cups: list[CupEval]) -> dict[str, object]:
    def med(xs: list[float]) -> float:
        return round(statistics.median(xs), 2) if xs else float("nan")

    n = len(scenes)
    return {
        "table": label,
        "scenes": n,
        "multi_share": round(sum(s.kind == "multi" for s in scenes) / max(n, 1), 3),
        "none_share": round(sum(s.kind == "none" for s in scenes) / max(n, 1), 3),
        "cups": len(cups),
        "pos_err_mm_median": med([c.position_error_mm for c in cups]),
        "ori_err_deg_median": med([c.orientation_error_deg for c in cups]),
        "seal_rate": round(sum(c.seals for c in cups) / max(len(cups), 1), 3),
        # Without ground truth there are no true objects to count: not measurable.
        "n_obj_match": round(
            sum(s.n_obj_match for s in scenes if s.kind != "none")
            / max(sum(s.kind != "none" for s in scenes), 1),
            3,
        )
        if all(s.has_truth for s in scenes)
        else float("nan"),
        "plan_ms_median": med([s.plan_ms for s in scenes]),
    }


def write_tables(
    summaries: list[dict[str, object]], cups: dict[str, list[CupEval]], out: Path
) -> list[Path]:
    """summary.csv, summary.md, cups.csv and error-distribution plots in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    keys = list(summaries[0]) if summaries else []
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(summaries)
    paths.append(out / "summary.csv")
    md = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    md += ["| " + " | ".join(str(s[k]) for k in keys) + " |" for s in summaries]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    paths.append(out / "summary.md")
    with (out / "cups.csv").open("w", newline="") as fh:
        fields = ["table", *CupEval.__dataclass_fields__]
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for label, rows in cups.items():
            for c in rows:
                w.writerow({"table": label, **asdict(c)})
    paths.append(out / "cups.csv")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for label, rows in cups.items():
        if rows:
            axes[0].hist([c.position_error_mm for c in rows], bins=30, alpha=0.5, label=label)
            axes[1].hist([c.orientation_error_deg for c in rows], bins=30, alpha=0.5, label=label)
    axes[0].set_xlabel("cup centre to true surface (mm)")
    axes[1].set_xlabel("approach vs true normal (deg)")
    for a in axes:
        a.set_ylabel("active cups")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=110)
    plt.close(fig)
    paths.append(out / "errors.png")
    return paths
