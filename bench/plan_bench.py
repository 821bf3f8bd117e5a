"""Benchmark plan() on the real Suction FCN scene: per-stage and total medians and spreads for
each gripper preset, and the dense (paper) engine against the sparse default.

Run: ``.venv/bin/python bench/plan_bench.py [--runs 30] [--dense-runs 3]``. Not part of the tests.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from planner import Gripper, PlannerConfig, PlanResult, Scene, plan
from planner.io import load_suction_fcn

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "suction_fcn_demo"


def run(scene: Scene, gripper: Gripper, config: PlannerConfig, runs: int) -> list[PlanResult]:
    plan(scene, gripper, config)  # warm caches (offline map, imports)
    out = []
    for _ in range(runs):
        out.append(plan(scene, gripper, config))
    return out


def wall(scene: Scene, gripper: Gripper, config: PlannerConfig, runs: int) -> list[float]:
    plan(scene, gripper, config)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        plan(scene, gripper, config)
        times.append((time.perf_counter() - t) * 1000)
    return times


def report(label: str, results: list[PlanResult], totals: list[float]) -> float:
    names = [s.name for s in results[0].trace]
    print(
        f"\n{label}  ({len(results)} runs; best: {results[0].kind}, "
        f"{results[0].ranked.count if results[0].ranked else 0} grasps)"
    )
    print(f"  {'stage':<14s} {'median ms':>10s} {'p10':>8s} {'p90':>8s}")
    for name in names:
        ms = [r.stage(name).ms for r in results]
        print(
            f"  {name:<14s} {statistics.median(ms):>10.2f} {np.percentile(ms, 10):>8.2f} "
            f"{np.percentile(ms, 90):>8.2f}"
        )
    med = statistics.median(totals)
    print(
        f"  {'total (wall)':<14s} {med:>10.2f} {np.percentile(totals, 10):>8.2f} "
        f"{np.percentile(totals, 90):>8.2f}"
    )
    contact = [s for r in results for s in r.trace if s.name == "contact"]
    if contact:
        # The contact stage's budget is 5 ms on this scene with two_cup (median).
        ms = [s.ms for s in contact]
        print(
            f"  contact stage: median {statistics.median(ms):.2f} ms, p90 "
            f"{np.percentile(ms, 90):.2f} ms; examined {contact[0].detail['examined']} of "
            f"{contact[0].count_in}, kept {contact[0].count_out}"
        )
    return med


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--dense-runs", type=int, default=3)
    ap.add_argument("--scene", default=str(REAL))
    args = ap.parse_args()
    scene = load_suction_fcn(args.scene)
    cfg = PlannerConfig()
    print(
        f"scene {scene.name} {scene.shape}, defaults (voxel {cfg.voxel_size * 1000:g} mm, "
        f"delta-alpha {cfg.angle_step_deg:g} deg)"
    )
    medians = {}
    for name in ("two_cup", "four_cup", "array_4x4"):
        g = Gripper.load(name)
        res = run(scene, g, cfg, args.runs)
        medians[name] = report(f"sparse  {name}", res, wall(scene, g, cfg, args.runs))
    if args.dense_runs < 1:  # --dense-runs 0: the sparse engine only
        return 0
    g = Gripper.load("two_cup")
    dcfg = cfg.with_(engine="dense")
    dres = run(scene, g, dcfg, args.dense_runs)
    dense = report("dense   two_cup", dres, [r.total_ms for r in dres])
    ratio = dense / medians["two_cup"]
    print(
        f"\ndense/sparse two_cup total: {dense:.0f} ms / {medians['two_cup']:.1f} ms = {ratio:.0f}x"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
