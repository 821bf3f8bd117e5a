"""plan() of two checkouts, interleaved: whole-plan medians and their ratio per scene and gripper.

The machine's speed drifts by up to 1.5x between hours and within a run, so two versions are
compared in alternating plans, not in separate runs: two persistent child processes, one
importing ``planner`` from ``--base`` (an older checkout, e.g. ``git worktree add /tmp/base
REV``) and one from this tree, take turns planning the same scene with the same gripper
(alternating which goes first). Scenes: the real Suction FCN scene, the built-in bin,
``make run``'s generated boxes bin, the boxes bin of seed 0 with its true map, and seed 7
seen from 0.8 m and 0.55 m, each with two and four cups; the 16-cup array on the real scene
and on ``make run``'s bin (three plans each). Prints the median total and the normal check's
and the ranking's medians for each.

Run: ``.venv/bin/python bench/plan_ab.py --base /tmp/base [--runs 9]``. Not part of the tests.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
from pathlib import Path
from typing import Any

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "suction_fcn_demo"
SCENES = ("real", "builtin bin", "make-run boxes", "boxes s0", "bin 0.8m s7", "bin 0.55m s7")


def worker(path: str, conn: Any) -> None:
    """In a child: import ``planner`` from ``path`` ("" for this tree), load the scenes, then
    plan each (scene, gripper) asked for and send back (total, normal check, ranking) ms."""
    if path:
        sys.path.insert(0, path)
    import time

    import planner
    from planner import Gripper, PlannerConfig, plan
    from planner.sim.bins import generate_bin
    from planner.sim.builtin import builtin_scene
    from planner.sources.files import load_suction_fcn
    from planner.sources.resolve import resolve_scene

    scenes = {
        "real": load_suction_fcn(REAL),
        "builtin bin": builtin_scene("bin"),
        "make-run boxes": resolve_scene("generated:boxes"),
        "boxes s0": generate_bin("boxes", 0)[0],
        "bin 0.8m s7": generate_bin("boxes", 7, camera_height=0.8)[0],
        "bin 0.55m s7": generate_bin("boxes", 7, camera_height=0.55)[0],
    }
    conn.send(planner.__file__)
    while (msg := conn.recv()) is not None:
        scene, gripper = msg
        t = time.perf_counter()
        r = plan(scenes[scene], Gripper.load(gripper), PlannerConfig())
        ms = (time.perf_counter() - t) * 1000
        stage = {s.name: s.ms for s in r.trace}
        conn.send((ms, stage.get("normal check", 0.0), stage.get("ranking", 0.0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="checkout whose planner is the baseline")
    ap.add_argument("--runs", type=int, default=9, help="plans per version and case")
    args = ap.parse_args()
    mp.set_start_method("spawn")
    pipes = {}
    for name, path in (("base", str(Path(args.base).resolve())), ("this", "")):
        mine, theirs = mp.Pipe()
        mp.Process(target=worker, args=(path, theirs), daemon=True).start()
        pipes[name] = mine
        print(f"{name}: {mine.recv()}", flush=True)
    cases = [(s, g) for s in SCENES for g in ("two_cup", "four_cup")] + [
        ("real", "array_4x4"),
        ("make-run boxes", "array_4x4"),
    ]
    for case in cases:
        for pipe in pipes.values():  # warm-up: compiled loops, caches
            pipe.send(case)
            pipe.recv()
        res: dict[str, list[tuple[float, float, float]]] = {"base": [], "this": []}
        for i in range(3 if case[1] == "array_4x4" else args.runs):
            for name in ("base", "this") if i % 2 == 0 else ("this", "base"):
                pipes[name].send(case)
                res[name].append(pipes[name].recv())
        b, t = ([statistics.median(x[j] for x in res[k]) for j in range(3)] for k in res)
        print(
            f"{case[0]:<15} {case[1]:<9} total {b[0]:7.1f} -> {t[0]:7.1f} ({b[0] / t[0]:.2f}x)"
            f"  normal {b[1]:6.1f} -> {t[1]:6.1f}  ranking {b[2]:6.1f} -> {t[2]:6.1f}",
            flush=True,
        )
    for pipe in pipes.values():
        pipe.send(None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
