"""The training data of the learned suction affordance (:mod:`planner.learn.train`):
generated bins with their physically based ground-truth seal maps (``truth_affordance``,
:mod:`planner.sim.lip_seal`), and the same bins seen again from tilted cameras.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from tqdm import tqdm

from planner.errors import ConfigError, InputFileError

TRAIN_SETS = ("boxes", "fruits", "daily")


def generate_training_bins(
    out: str | Path,
    count_per_set: int,
    seed: int = 20000,
    sets: tuple[str, ...] = TRAIN_SETS,
    width: int = 320,
    height: int = 240,
    camera_heights: tuple[float, float] = (0.45, 0.85),
) -> list[Path]:
    """Generate ``count_per_set`` bins of each set into ``out`` (``.npz``, with truth), bin k of
    a set from seed ``seed + k``, each seen from a camera height drawn uniformly from
    ``camera_heights`` metres (seeded by the bin's seed). Bins already there are kept, so an
    interrupted run resumes where it stopped. Returns the paths of all bins."""
    from planner.sim.bins import generate_bin

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [(s, seed + k) for k in range(count_per_set) for s in sets]
    paths = []
    for obj_set, s in tqdm(jobs, desc="generate training bins", unit="bin"):
        path = folder / f"{obj_set}-{s:05d}.npz"
        paths.append(path)
        if path.is_file():
            continue
        h = float(np.random.default_rng([s, 7]).uniform(*camera_heights))
        scene, _ = generate_bin(obj_set, s, width=width, height=height, camera_height=h)
        tmp = path.with_suffix(".tmp.npz")
        scene.save(tmp)
        # Renamed once complete: a bin cut off mid-write is never taken for a whole one.
        tmp.replace(path)
    return paths


@dataclass(frozen=True)
class Sample:
    """One training bin: measured depth (H, W) metres, ground-truth seal map (H, W) in [0, 1],
    intrinsics (3, 3), optional colour (H, W, 3) uint8, and its name."""

    depth: np.ndarray
    target: np.ndarray
    K: np.ndarray
    color: np.ndarray | None
    name: str


TARGETS = ("seal", "suction")
"""What a model learns: the ground-truth seal map, or SuctionNet-1Billion's suction score, the
seal map times the wrench score (:mod:`planner.sim.wrench`)."""


def load_samples(folder: str | Path, tilted_views: int = 0, targets: str = "seal") -> list[Sample]:
    """Every generated bin (``*.npz`` with ``truth_affordance``) in ``folder``, by name, and
    after each ``tilted_views`` re-renderings of it from tilted cameras
    (:func:`tilted_view`), cached under ``folder/tilted`` once rendered. ``targets``: one of
    :data:`TARGETS`."""
    if targets not in TARGETS:
        raise ConfigError(f"targets {targets!r}: unknown, expected one of {list(TARGETS)}")
    from planner.scene import Scene

    root = Path(folder)
    files = sorted(p for p in root.glob("*.npz") if not p.name.endswith(".tmp.npz"))
    if not files:
        raise InputFileError(
            f"--bins {str(root)!r}: no .npz bins, expected bins from 'multicup scenes "
            "generate' (or pass --generate N to make them)"
        )
    out = []
    for f in files:
        s = Scene.load(f)
        if "affordance" not in s.truth:
            raise InputFileError(
                f"bin {str(f)!r}: no ground-truth seal map (truth_affordance), expected a bin "
                "from 'multicup scenes generate'"
            )
        target = np.asarray(s.truth["affordance"], dtype=np.float32)
        if targets == "suction":
            from planner.sim.wrench import scene_wrench_map

            target = target * scene_wrench_map(s.truth, s.K.astype(np.float64))
        out.append(
            Sample(s.depth.astype(np.float32), target, s.K.astype(np.float64), s.color, s.name)
        )
        suffix = "" if targets == "seal" else f"-{targets}"
        for v in range(tilted_views):
            cache = root / "tilted" / f"{s.name}-t{v}{suffix}.npz"
            if cache.is_file():
                with np.load(cache) as z:
                    out.append(Sample(z["depth"], z["target"], z["K"], None, cache.stem))
                continue
            rng = np.random.default_rng([zlib.crc32(s.name.encode()), v])
            view = tilted_view(s.truth, s.depth.shape, rng, cache.stem, targets=targets)
            cache.parent.mkdir(exist_ok=True)
            tmp = cache.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, depth=view.depth, target=view.target, K=view.K)
            tmp.replace(cache)
            out.append(view)
    return out


def tilted_pose(rng: np.random.Generator) -> np.ndarray:
    """T_world_camera (4, 4) of a camera 0.5-0.85 m from a point near the tote's centre, its
    axis tilted 0-40 deg from straight down in a random direction, with a random roll: what
    a cell's camera mounted off to one side sees (the tote's walls and the floor beyond)."""
    tilt = math.radians(rng.uniform(0.0, 40.0))
    az = rng.uniform(0.0, 2 * math.pi)
    dist = rng.uniform(0.5, 0.85)
    target = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), 0.04])
    pos = target + dist * np.array(
        [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
    )
    z = (target - pos) / np.linalg.norm(target - pos)
    roll = rng.uniform(0.0, 2 * math.pi)
    hint = np.array([math.cos(roll), math.sin(roll), 0.0])
    x = np.cross(hint, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = pos
    return T


def tilted_view(
    truth: dict[str, np.ndarray],
    shape: tuple[int, int],
    rng: np.random.Generator,
    name: str,
    cup_radius: float = 0.01,
    targets: str = "seal",
) -> Sample:
    """A generated bin's true meshes seen again from :func:`tilted_pose`, with the bins'
    sensor model (noise growing with the square of the distance, dropouts at depth edges)
    and its ground-truth seal map (:func:`planner.sim.lip_seal.lip_seal_map`), times the
    wrench score from that camera with ``targets="suction"``."""
    from planner.sim.lip_seal import lip_seal_map as truth_affordance
    from planner.sim.primitives import intrinsics
    from planner.sim.raycast import cast
    from planner.sim.truth_meshes import camera_frame_meshes

    h, w = shape
    K = intrinsics(w, h)
    pose = tilted_pose(rng)
    meshes = camera_frame_meshes({**truth, "camera_pose": pose})
    depth, obj, normals = cast(list(meshes), K, w, h)
    target = truth_affordance(depth, K, normals, obj, cup_radius)
    if targets == "suction":
        from planner.sim.wrench import scene_wrench_map

        seen = {"camera_pose": pose, "depth": depth, "normals": normals, "object_id": obj}
        target = target * scene_wrench_map({**truth, **seen}, K, cup_radius)
    sigma = 0.0006 + 0.0012 * (depth / 0.7) ** 2
    measured = depth + rng.normal(size=depth.shape) * sigma
    gy, gx = np.gradient(depth)
    edge = ndimage.binary_dilation(np.hypot(gx, gy) > 0.006, iterations=1)
    drop = (edge & (rng.random(depth.shape) < 0.7)) | (rng.random(depth.shape) < 0.002)
    measured[drop | (obj < 0)] = 0.0
    return Sample(
        np.clip(measured, 0.0, None).astype(np.float32), target.astype(np.float32), K, None, name
    )
