"""Benchmark the learned affordance: milliseconds per 640x480 frame (median and spread), on the
real Suction FCN scene and on a generated bin, against the 60 ms budget of a pick.

Run: ``.venv/bin/python bench/affordance_bench.py [--runs 30] [--model FILE]``. Not part of the
tests. torch uses its default thread count (one per core).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from planner.affordance.learned import get_model

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "suction_fcn_demo"
BUDGET_MS = 60.0


def frames() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, depth (480, 640) metres, K (3, 3)) of the frames to time."""
    out = []
    if REAL.is_dir():
        from planner.sources.files import load_suction_fcn

        s = load_suction_fcn(REAL)
        out.append(("real Suction FCN scene", s.depth, s.K))
    from planner.sim.bins import generate_bin

    b, _ = generate_bin("boxes", 0)
    out.append(("generated boxes bin (0.55 m)", b.depth, b.K))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    model = get_model(args.model)
    print(f"model {model.path}  torch threads {torch.get_num_threads()}")
    for name, depth, K in frames():
        model.predict(depth, K)  # warm up (allocator, kernels)
        ms = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            model.predict(depth, K)
            ms.append(1000 * (time.perf_counter() - t0))
        med = statistics.median(ms)
        q = statistics.quantiles(ms, n=10)
        print(
            f"{name:<30s} {depth.shape[1]}x{depth.shape[0]}  median {med:6.1f} ms  "
            f"p10 {q[0]:6.1f}  p90 {q[-1]:6.1f}  budget ratio {med / BUDGET_MS:.2f}"
        )


if __name__ == "__main__":
    main()
