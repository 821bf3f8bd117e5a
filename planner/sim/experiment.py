"""The simulated picking experiment: clear bins pick by pick, multiple-cup (the paper's hybrid
planner) against single-cup, and compare picks per hour.

Execution is kinematic: a planned grasp lifts when every active cup seals under the independent
seal judge on the true meshes (:mod:`planner.sim.seal_judge`, the grasp's own approach; a
cup whose cylinder hits the tote or another object fails too); then each object under sealing
cups is lifted when its load per cup (mass / cups on it) stays under the capacity. Lifted
objects leave the MuJoCo bin, the rest resettle, the camera looks again.

Cycle-time model (documented, not measured on a robot): every attempt costs
``motion_s`` seconds of robot motion (approach, grasp, lift, place, return) plus the measured
planning time. PPH = 3600 * objects picked / total time.
"""

from __future__ import annotations

import csv
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from planner.config import PlannerConfig
from planner.geometry.camera import project
from planner.gripper import Gripper
from planner.pipeline.run import plan
from planner.result import Grasp
from planner.scene import Scene
from planner.sim.bins import generate_bin, render_bin
from planner.sim.seal_judge import CupSeal, SealJudge, all_sealed, cylinder_hit

PAPER_PPH = {"boxes": (467, 677), "fruits": (472, 779), "daily": (502, 583)}
"""(single-cup, multiple-cup) picks per hour reported by the paper."""


@dataclass(frozen=True)
class TrialResult:
    set: str
    mode: str
    seed: int
    objects: int
    attempts: int
    picked: int
    multi_attempts: int
    successes: int
    plan_s: float
    motion_s: float
    seal_failures: int = 0
    """Attempts where some active cup did not seal under the judge."""
    cylinder_hits: int = 0
    """Attempts where a cup's cylinder hit the tote or another object."""

    @property
    def pph(self) -> float:
        total = self.motion_s + self.plan_s
        return 3600.0 * self.picked / total if total > 0 else 0.0


def lifted_by(seals: tuple[CupSeal, ...], masses: np.ndarray, capacity_kg: float) -> list[int]:
    """Object indices (0-based) lifted by cups with the judge's ``seals``: none unless every
    cup seals; then each object whose mass (kg, ``masses`` (N,)) per cup on it is at most
    ``capacity_kg``."""
    if not all_sealed(seals):
        return []
    cups_on: dict[int, int] = {}
    for s in seals:
        cups_on[s.object_id] = cups_on.get(s.object_id, 0) + 1
    return sorted(
        oid - 1 for oid, n in cups_on.items() if oid > 0 and masses[oid - 1] / n <= capacity_kg
    )


def lifted_objects(
    scene: Scene,
    grasp: Grasp,
    gripper: Gripper,
    capacity_kg: float,
    judge: SealJudge | None = None,
) -> list[int]:
    """Object indices (0-based) ``grasp`` lifts out of ``scene`` (:func:`lifted_by` on the
    judge's verdicts; the judge is built from ``scene.truth`` when not given)."""
    seals = (judge or SealJudge.from_scene(scene)).grasp(grasp, gripper)
    return lifted_by(seals, np.asarray(scene.truth["masses"]), capacity_kg)


def run_trial(
    obj_set: str,
    mode: str,
    seed: int,
    gripper: Gripper,
    config: PlannerConfig,
    capacity_kg: float = 0.5,
    motion_s: float = 7.0,
    budget_factor: float = 2.0,
    width: int = 640,
    height: int = 480,
    n_objects: int | None = None,
    affordance: str = "truth",
) -> TrialResult:
    """Clear one bin; ``mode`` "multi" (hybrid planner) or "single". ``affordance``: the map
    the planner is given ("truth": the bin's ground-truth seal map; "analytic"; "learned" or
    "learned:FILE"), computed anew on every re-rendered scene. Lifts are judged on the true
    meshes whatever the map."""
    from planner.scene import apply_affordance

    cfg = config.with_(mode="hybrid" if mode == "multi" else "single")
    scene, sim = generate_bin(obj_set, seed, n_objects=n_objects, width=width, height=height)
    rng = np.random.default_rng(seed + 7919)
    n = int(sim.present.sum())  # objects that stayed in the bin
    budget = int(np.ceil(budget_factor * n))
    attempts = picked = multi = successes = seal_failures = cylinder_hits = 0
    plan_s = 0.0
    masses = np.asarray(scene.truth["masses"])
    blocked = np.zeros(scene.shape, dtype=bool)  # spots that already failed: not tried again
    while sim.present.any() and attempts < budget:
        seen = apply_affordance(scene, affordance, gripper.cup_radius).affordance
        aff = np.where(blocked, 0.0, seen).astype(np.float32)
        t0 = time.perf_counter()
        r = plan(scene.with_affordance(aff), gripper, cfg)
        plan_s += time.perf_counter() - t0
        if r.best is None:
            break  # nothing graspable left in view
        attempts += 1
        g = r.best
        multi += g.kind == "multi"
        seals = SealJudge.from_scene(scene).grasp(g, gripper)
        seal_failures += not all_sealed(seals)
        cylinder_hits += any(cylinder_hit(c) for c in seals)
        lifted = lifted_by(seals, masses, capacity_kg)
        if lifted:
            picked += len(lifted)
            successes += 1
            sim.remove(lifted)
            blocked[:] = False
        else:
            for u, v in np.rint(project(g.cup_centers[g.active], scene.K)).astype(int):
                if 0 <= v < scene.shape[0] and 0 <= u < scene.shape[1]:
                    blocked[max(v - 6, 0) : v + 7, max(u - 6, 0) : u + 7] = True
        scene = render_bin(
            sim.items, sim.poses(), sim.present, sim.tote, rng, width, height, name=scene.name
        )
    return TrialResult(
        obj_set,
        mode,
        seed,
        n,
        attempts,
        picked,
        multi,
        successes,
        plan_s,
        attempts * motion_s,
        seal_failures,
        cylinder_hits,
    )


def _successes(ts: list[TrialResult]) -> int:
    return sum(t.successes for t in ts)


def report(results: list[TrialResult], out: Path) -> list[Path]:
    """trials.csv, summary.csv/.md (per set and mode, with the multi/single PPH ratio beside the
    paper's) and pph.png."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "trials.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=[*TrialResult.__dataclass_fields__, "pph"])
        w.writeheader()
        for t in results:
            w.writerow({**asdict(t), "pph": round(t.pph, 1)})
    rows = []
    for s in sorted({t.set for t in results}):
        by_mode = {}
        for m in ("single", "multi"):
            ts = [t for t in results if t.set == s and t.mode == m]
            if not ts:
                continue
            att = sum(t.attempts for t in ts)
            picked = sum(t.picked for t in ts)
            total_s = sum(t.motion_s + t.plan_s for t in ts)
            by_mode[m] = 3600 * picked / total_s if total_s else 0.0
            rows.append(
                {
                    "set": s,
                    "mode": m,
                    "trials": len(ts),
                    "objects": sum(t.objects for t in ts),
                    "attempts": att,
                    "picked": picked,
                    "success_rate": round(_successes(ts) / max(att, 1), 3),
                    "objects_per_attempt": round(picked / max(att, 1), 3),
                    "multi_cup_attempts": sum(t.multi_attempts for t in ts),
                    "seal_failures": sum(t.seal_failures for t in ts),
                    "cylinder_hits": sum(t.cylinder_hits for t in ts),
                    "pph": round(by_mode[m], 1),
                    "plan_ms_per_attempt": round(1000 * sum(t.plan_s for t in ts) / max(att, 1), 1),
                }
            )
        if "single" in by_mode and "multi" in by_mode and by_mode["single"] > 0:
            p = PAPER_PPH[s]
            rows.append(
                {
                    "set": s,
                    "mode": "ratio multi/single",
                    "pph": round(by_mode["multi"] / by_mode["single"], 2),
                    "paper": f"{p[1] / p[0]:.2f} ({p[0]} -> {p[1]} PPH)",
                }
            )
    keys = [
        "set",
        "mode",
        "trials",
        "objects",
        "attempts",
        "picked",
        "success_rate",
        "objects_per_attempt",
        "multi_cup_attempts",
        "seal_failures",
        "cylinder_hits",
        "plan_ms_per_attempt",
        "pph",
        "paper",
    ]
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    md = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    md += ["| " + " | ".join(str(r.get(k, "")) for k in keys) + " |" for r in rows]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = sorted({t.set for t in results})
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.arange(len(sets))
    for k, m in enumerate(("single", "multi")):
        vals = [next((r["pph"] for r in rows if r["set"] == s and r["mode"] == m), 0) for s in sets]
        ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, label=f"simulated {m}")
        paper = [PAPER_PPH[s][k] for s in sets]
        ax.scatter(
            x + (k - 0.5) * 0.38,
            paper,
            color="k",
            marker="_",
            s=300,
            label="paper" if k == 0 else None,
        )
    ax.set_xticks(x, sets)
    ax.set_ylabel("picks per hour")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "pph.png", dpi=110)
    plt.close(fig)
    return [out / "trials.csv", out / "summary.csv", out / "summary.md", out / "pph.png"]
