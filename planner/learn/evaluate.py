"""Evaluating affordance maps in the manner of SuctionNet-1Billion.

SuctionNet-1Billion (Cao, Fang, Liu, Lu, IEEE RA-L 2021) scores a suction map by its top-k
suction points after non-maximum suppression: the share that seal when judged on the true
object surfaces, for k = 1, 10, 50, and AP, the mean of those precisions over k = 1 .. 50.
Here every point is a cup of the gripper's radius centred on the measured surface at the
pixel and approached along the measured normal reversed; the verdict is the independent seal
judge's on the scene's TRUE meshes (:mod:`planner.sim.seal_judge`), which never sees a map.
A map that offers fewer than k points fails the missing ones.

Three maps side by side: the learned map (:mod:`planner.affordance.learned`, on the depth alone),
the analytic estimate (:mod:`planner.affordance.analytic`) and the normal-variance baseline (the
standard non-learned SuctionNet baseline: one minus the normalised local standard deviation of the
surface normals within the cup's footprint). The two non-learned maps are given the object mask
(what background subtraction gives, as ``multicup eval`` does); the learned map is not.

On the real Suction FCN scene (no truth) the learned map is compared with the Suction FCN map:
the share of its top-50 points where Suction FCN gives at least 0.5, and a precision/recall
curve against the FCN map thresholded at 0.5.
"""

from __future__ import annotations

import csv
from dataclasses import asdict
from pathlib import Path
from typing import Any

from planner.affordance.learned import get_model
from planner.learn.real import (
    FCN_THRESHOLD,
    GraspAgreement,
    RealSceneAgreement,
    grasp_in_fcn,
    multi_grasp_rate,
    real_scene_agreement,
    suction_fcn_foreground,
)
from planner.learn.topk import (
    K_VALUES,
    MAP_NAMES,
    SceneTopK,
    SuctionPoints,
    TopKSummary,
    average_precision,
    evaluate_topk,
    judge_points,
    normal_variance_affordance,
    precision_at,
    scene_maps,
    summarize_topk,
    top_points,
)
from planner.scene import Scene
from planner.sources.folder import load_scene_folder

__all__ = [
    "FCN_THRESHOLD",
    "K_VALUES",
    "MAP_NAMES",
    "GraspAgreement",
    "RealSceneAgreement",
    "SceneTopK",
    "SuctionPoints",
    "TopKSummary",
    "average_precision",
    "cmd_eval",
    "evaluate_topk",
    "grasp_in_fcn",
    "judge_points",
    "load_eval_scenes",
    "multi_grasp_rate",
    "normal_variance_affordance",
    "precision_at",
    "real_scene_agreement",
    "scene_maps",
    "suction_fcn_foreground",
    "summarize_topk",
    "top_points",
    "write_report",
]


def write_report(
    summary: list[TopKSummary],
    rows: list[SceneTopK],
    out: Path,
    real: dict[str, RealSceneAgreement] | None = None,
    grasps: list[GraspAgreement] | None = None,
    multi_rates: dict[str, float] | None = None,
) -> list[Path]:
    """summary.md / summary.csv (the side-by-side table), scenes.csv and, with a real scene,
    pr.png; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "summary.csv", out / "scenes.csv", out / "summary.md"]
    with paths[0].open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(TopKSummary.__dataclass_fields__))
        w.writeheader()
        w.writerows(asdict(s) for s in summary)
    with paths[1].open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(SceneTopK.__dataclass_fields__))
        w.writeheader()
        w.writerows(asdict(r) for r in rows)
    md = [
        "| set | map | scenes | P@1 | P@10 | P@50 | AP |",
        "|---|---|---|---|---|---|---|",
    ]
    md += [
        f"| {s.set} | {s.map} | {s.scenes} | {s.p1:.2f} | {s.p10:.2f} | {s.p50:.2f} | {s.ap:.2f} |"
        for s in summary
    ]
    if multi_rates:
        md += ["", "| map | four_cup multiple-cup grasp rate (fruits) |", "|---|---|"]
        md += [f"| {k} | {v:.2f} |" for k, v in multi_rates.items()]
    if real:
        md += [
            "",
            "| real scene map | top-50 on FCN >= 0.5 | FCN's own top-50 | AP vs FCN >= 0.5 |",
            "|---|---|---|---|",
        ]
        md += [
            f"| {name} | {r.top50_in_fcn:.2f} | {r.fcn_top50_in_fcn:.2f} | {r.pr_ap:.2f} |"
            for name, r in real.items()
        ]
        first = next(iter(real.values()))
        md += [
            "",
            f"{first.fcn_positive:.3f} of the pixels with a reading are FCN-positive.",
            "",
            "| threshold | " + " | ".join(f"P / R {n}" for n in real) + " |",
            "|---|" + "---|" * len(real),
        ]
        for i, t in enumerate(first.thresholds):
            cells = [f"{r.precision[i]:.2f} / {r.recall[i]:.2f}" for r in real.values()]
            md.append(f"| {t:.2f} | " + " | ".join(cells) + " |")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4.5, 4))
        for name, r in real.items():
            ax.plot(r.recall, r.precision, marker=".", label=name)
        ax.set_xlabel("recall (Suction FCN >= 0.5)")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=8)
        ax.set_title("learned vs Suction FCN, real scene")
        fig.tight_layout()
        fig.savefig(out / "pr.png", dpi=110)
        plt.close(fig)
        paths.append(out / "pr.png")
    if grasps:
        md += [
            "",
            "| map | gripper | best grasp | active cups | active cups on FCN >= 0.5 | grasps "
            "| first with every active cup on FCN >= 0.5 |",
        ]
        md += ["|---|---|---|---|---|---|---|"]
        md += [
            f"| {g.map} | {g.gripper} | {g.kind} | {g.active} | {g.active_in_fcn} | {g.grasps} "
            f"| {f'rank {g.first_all_in_fcn}' if g.first_all_in_fcn else 'none'} |"
            for g in grasps
        ]
    paths[2].write_text("\n".join(md) + "\n")
    return paths


def load_eval_scenes(folder: Path) -> list[Scene]:
    """The generated bins (``*.npz`` with truth meshes) of a folder."""
    from planner.errors import InputFileError
    from planner.sim.truth_meshes import has_meshes

    scenes = load_scene_folder(folder)
    bad = [s.name for s in scenes if not has_meshes(s.truth)]
    if bad:
        raise InputFileError(
            f"--scenes {str(folder)!r}: {bad[:3]} carry no true meshes, expected bins from "
            "'multicup scenes generate'"
        )
    return scenes


def cmd_eval(args: Any) -> int:
    """``multicup affordance eval``: the side-by-side table on generated bins, or the
    agreement with Suction FCN on a Suction FCN folder; tables under ``--out``."""
    from planner.gripper import Gripper
    from planner.sources.files import load_suction_fcn

    model = get_model(args.model)
    radius = Gripper.load(args.gripper).cup_radius
    folder = Path(args.scenes)
    out = Path(args.out)
    if (folder / "test-results.h5").is_file():
        scene = load_suction_fcn(folder)
        fg = suction_fcn_foreground(folder)
        maps = {
            "learned": model.predict(scene.depth, scene.K, scene.color),
            "learned + background mask": model.predict(scene.depth, scene.K, scene.color, fg),
        }
        real = {name: real_scene_agreement(scene, m, radius) for name, m in maps.items()}
        grasps = [
            grasp_in_fcn(scene, m, g, name)
            for g in ("two_cup", "four_cup")
            for name, m in (*maps.items(), ("suction_fcn", scene.affordance))
        ]
        paths = write_report([], [], out, real=real, grasps=grasps)
    else:
        scenes = load_eval_scenes(folder)
        rows = evaluate_topk(scenes, model, radius, progress=True)
        rates = None
        fruit = [s for s in scenes if s.name.startswith("fruits")]
        if fruit:
            fruit_maps = [scene_maps(s, model, radius) for s in fruit]
            rates = {
                n: multi_grasp_rate(fruit, [m[n] for m in fruit_maps])
                for n in MAP_NAMES
                if all(n in m for m in fruit_maps)
            }
            rates["truth"] = multi_grasp_rate(fruit, [s.affordance for s in fruit])
        paths = write_report(summarize_topk(rows), rows, out, multi_rates=rates)
    print((out / "summary.md").read_text())
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
