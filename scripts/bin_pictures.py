"""Depth images and ground-truth affordance of one generated bin per object set, side by side.

Run: ``.venv/bin/python scripts/bin_pictures.py [--out docs/screenshots/bins.png]``.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from PIL import Image

from planner.sim.bins import generate_bin


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/screenshots/bins.png")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sheet = Image.new("RGB", (960, 480), "white")
    for k, obj_set in enumerate(("boxes", "fruits", "daily")):
        scene, _ = generate_bin(obj_set, args.seed)
        d = scene.depth
        valid = d > 0
        lo, hi = np.percentile(d[valid], [1, 99])
        grey = np.where(valid, 1 - np.clip((d - lo) / (hi - lo), 0, 1), 0) * 255
        sheet.paste(
            Image.fromarray(grey.astype(np.uint8)).convert("RGB").resize((320, 240)), (k * 320, 0)
        )
        a = scene.truth["affordance"]
        rgb = np.stack([a, 0.3 * a, 1 - a], axis=-1) * (scene.truth["object_id"] > 0)[..., None]
        sheet.paste(
            Image.fromarray((rgb * 255).astype(np.uint8)).resize((320, 240)), (k * 320, 240)
        )
    sheet.save(args.out)
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
