"""Fuzz the planner's public surface: ``plan()`` on random and broken arrays, grippers and
configs, every file reader on corrupt bytes, and the ``multicup plan`` command.

Each case must end in a result or a :class:`planner.MulticupError`; anything else is a crash,
a case over the per-case time limit is a hang (cases run in a worker process that the parent
kills and restarts), and a result that breaks the planner's promises is wrong: a
``to_dict()`` that is not strict JSON, an active cup farther than the contact tolerance from
every affordable point, a non-finite or non-rigid pose, a grasp not bound to its gripper.

Run: ``.venv/bin/python bench/fuzz_planner.py [--cases 10000] [--seed 0] [--timeout 30]``.
Prints counts per outcome and per case family, and the first few failures in full.
Not part of the tests (``tests/test_fuzz_planner.py`` is the bounded version).

Longer than the house's 400 lines on purpose: a bench script runs as a lone file (no package
around it to import helpers from), and its three parts, the case families, the watchdog
worker and the promises checked, are read together when a case fails.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import multiprocessing as mp
import sys
import tempfile
import time
import traceback
import zipfile
from collections import Counter
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from planner.sim.sensor_faults import DEPTH_FAULTS, with_fault

OUTCOMES = ("ok", "project_error", "crash", "hang", "wrong")

MAX_CUP_OFFSET_M = 0.003
"""An active cup farther than this (or the contact tolerance) from every affordable point is
a wrong grasp."""

NASTY = [
    float("nan"),
    float("inf"),
    -float("inf"),
    -1.0,
    0.0,
    1e-12,
    1e300,
    -1e300,
    10**400,
    True,
    "x",
    None,
    [1, 2],
]
"""Values that no numeric field should accept silently."""

CONFIG_SANE: dict[str, list[Any]] = {
    "voxel_size": [0.004, 0.005, 0.008, 0.0001, 1.0],
    "angle_step_deg": [10.0, 15.0, 30.0, 2.5, 1.0, 90.0],
    "min_points_per_voxel": [0, 2, 10, 50],
    "normal_tol_deg": [5.0, 15.0, 45.0, 90.0],
    "theta_max_deg": [0.0, 30.0, 60.0, 90.0],
    "min_cups": [1, 2, 3, 63],
    "affordance_threshold": [0.0, 0.5, 0.99, 1.0],
    "normal_smoothing_px": [0.0, 1.5, 10.0],
    "key_percentile": [0.0, 50.0, 100.0],
    "engine": ["sparse", "sparse", "dense", "gpu"],
    "tcp_domain": ["padded", "same"],
    "contact_tol": [None, 0.001, 0.02, 1.0],
    "normal_check": ["remove", "relax"],
    "cluster_depth_gap": [0.001, 0.01, 1.0],
    "cluster_min_pixels": [0, 20, 10**6],
    "score_tie_tol": [0.0, 0.05, 1.0],
    "nms": [True, False],
    "nms_distance": [0.001, 0.01, 1.0],
    "fallback_rotation_weight": [0.0, 0.1, 10.0],
    "max_memory_bytes": [2**20, 2**31],
    "mode": ["hybrid", "single"],
}


# -- case generation (deterministic in (seed, index)) ---------------------------------------


def _clean_depth(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A floor with a few raised boxes and some noise, metres."""
    d = np.full((h, w), rng.uniform(0.4, 1.2))
    for _ in range(int(rng.integers(0, 4))):
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        d[r0 : r0 + int(rng.integers(1, h + 1)), c0 : c0 + int(rng.integers(1, w + 1))] -= (
            rng.uniform(0.02, 0.2)
        )
    d += rng.normal(0, rng.choice([0.0, 0.0005, 0.003]), d.shape)
    return np.maximum(d, 0.05)  # stacked boxes may not reach through the camera


def _depth(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A clean depth image, then one of the sensor's (or the caller's) sins."""
    d = _clean_depth(rng, h, w)
    # Weights in the order of DEPTH_FAULTS: none, spikes, nan, inf, zeros, negative, huge, mm,
    # flat.
    sins = rng.choice(DEPTH_FAULTS, p=[0.35, 0.3, 0.03, 0.02, 0.12, 0.03, 0.02, 0.01, 0.12])
    d = with_fault(d, str(sins), rng, max(1, int(rng.integers(1, max(2, d.size // 20)))))
    return np.maximum(d, 0.0) if sins in ("none", "spikes", "zeros", "flat") else d


def _intrinsics(rng: np.random.Generator, h: int, w: int, z: float = 0.7) -> Any:
    # Mostly pixels of 0.7-2 mm at the scene's depth, so that cells fill and cups fit.
    f = max(1.0, z) * rng.uniform(500, 1400) if rng.random() < 0.8 else rng.uniform(150, 1500)
    k = np.array([[f, 0, w / 2], [0, f * rng.uniform(0.9, 1.1), h / 2], [0, 0, 1]])
    kind = rng.choice(["ok"] * 40 + ["zeros", "negative", "nan", "tiny", "huge", "row", "shape"])
    if kind == "zeros":
        return np.zeros((3, 3))
    if kind == "negative":
        k[0, 0] = -f
    elif kind == "nan":
        k[0, 2] = np.nan
    elif kind == "tiny":
        k[0, 0] = k[1, 1] = 10 ** rng.uniform(-6, 0)
    elif kind == "huge":
        k[0, 0] = k[1, 1] = 10 ** rng.uniform(6, 300)
    elif kind == "row":
        k[2] = [0, 0, 2]
    elif kind == "shape":
        return k[:2]
    return k


def _affordance(rng: np.random.Generator, h: int, w: int) -> Any:
    kind = rng.choice(
        ["smooth"] * 20 + ["const", "analytic", "none", "nan", "big", "shape", "bool", "str"]
    )
    if kind == "analytic":
        return "analytic"
    if kind == "none":
        return None
    if kind == "str":
        return "truth"
    if kind == "const":
        return np.full((h, w), rng.uniform(0, 1), np.float32)
    a = np.clip(rng.uniform(0.3, 1.2) - rng.uniform(0, 0.6, (h, w)), 0, 1)
    if kind == "nan":
        a[0, 0] = np.nan
    elif kind == "big":
        a *= 3
    elif kind == "shape":
        a = a[:, :-1]
    elif kind == "bool":
        return a > 0.5
    return a


def _gripper(rng: np.random.Generator) -> Any:
    from planner import Gripper

    kind = rng.choice(["two_cup"] * 4 + ["four_cup"] * 2 + ["array_4x4", "random", "nasty"])
    if kind not in ("random", "nasty"):
        return Gripper.load(str(kind))
    n = int(rng.integers(1, 7))
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = rng.uniform(0.0, 0.08, n)
    pos: Any = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(n)], axis=1)
    radius: Any = rng.uniform(0.003, 0.015)
    channels: Any = ()
    stroke: Any = 0.008
    if kind == "nasty":
        what = rng.choice(["far", "inf", "nan", "radius", "channels", "stroke", "z", "list"])
        if what == "far":
            pos[0, 0] = rng.choice([1e300, 5.0, 2.5, 1e6])
        elif what == "inf":
            pos[0, 1] = np.inf
        elif what == "nan":
            pos[0, 0] = np.nan
        elif what == "radius":
            radius = NASTY[int(rng.integers(0, 9))]
        elif what == "channels":
            channels = tuple([-1] * n) if rng.random() < 0.5 else (1.5,) * n
        elif what == "stroke":
            stroke = rng.choice([np.nan, -0.001, 0.5, np.inf])
        elif what == "z":
            pos[0, 2] = 0.01
        elif what == "list":
            pos = [["a", 0, 0]]
    return Gripper("fuzz", pos, radius, channels, stroke)


def _config(rng: np.random.Generator) -> Any:
    from planner import PlannerConfig

    changes: dict[str, Any] = {}
    for name in rng.choice(sorted(CONFIG_SANE), int(rng.integers(0, 4)), replace=False):
        pool = CONFIG_SANE[str(name)]
        changes[str(name)] = (
            NASTY[int(rng.integers(len(NASTY)))]
            if rng.random() < 0.15
            else pool[rng.integers(len(pool))]
        )
    if changes.get("engine") == "dense" and rng.random() < 0.7:
        changes["engine"] = "sparse"  # keep the slow reference engine to a few cases
    return PlannerConfig(**changes)


def _cost(rng: np.random.Generator) -> Any:
    kind = rng.choice(["none"] * 30 + ["nan", "inf", "shape", "negative", "list"])
    if kind == "none":
        return None
    if kind == "nan":
        return lambda p, r: np.full(p.shape[0], np.nan)
    if kind == "inf":
        return lambda p, r: np.full(p.shape[0], np.inf)
    if kind == "shape":
        return lambda p, r: np.zeros(p.shape[0] + 1)
    if kind == "negative":
        return lambda p, r: -np.linalg.norm(p, axis=1)
    return lambda p, r: ["a"] * p.shape[0]


def _pose(rng: np.random.Generator) -> Any:
    kind = rng.choice(["none"] * 30 + ["ok"] * 5 + ["nan", "far", "scaled", "shape"])
    if kind == "none":
        return None
    p, r = rng.normal(0, 0.3, 3), np.eye(3)
    if kind == "nan":
        p[0] = np.nan
    elif kind == "far":
        p[0] = 1e9
    elif kind == "scaled":
        r = 2 * r
    elif kind == "shape":
        return (p[:2], r)
    return (p, r)


# -- checks ---------------------------------------------------------------------------------


def _strict_json(value: Any) -> str:
    return json.dumps(value, allow_nan=False)


def check_result(result: Any, gripper: Any, config: Any) -> str:
    """'' when ``result`` keeps the planner's promises, else what is wrong."""
    from scipy.spatial import cKDTree

    try:
        _strict_json(result.to_dict())
    except (ValueError, TypeError) as exc:
        return f"to_dict is not strict JSON: {exc}"
    if result.gripper is not gripper:
        return "PlanResult.gripper is not the planning gripper"
    pts = result.artifacts.points.points if result.artifacts is not None else np.zeros((0, 3))
    tree = cKDTree(pts) if len(pts) else None
    for g in result.grasps[:10]:
        if g.gripper_digest != gripper.digest or g.gripper_name != gripper.name:
            return "grasp not bound to its gripper"
        if not (np.isfinite(g.position).all() and np.isfinite(g.rotation).all()):
            return "non-finite pose"
        if not np.allclose(g.rotation @ g.rotation.T, np.eye(3), atol=1e-6):
            return "rotation not orthonormal"
        tilt = float(np.degrees(np.arccos(np.clip(g.rotation[2, 2], -1.0, 1.0))))
        if tilt > config.theta_max_deg + 1e-6:
            return (
                f"approach {tilt:.3f} deg off the camera axis, theta_max {config.theta_max_deg:g}"
            )
        n_on = int(g.active.sum())
        if g.kind == "multi" and n_on < config.min_cups:
            return f"multi grasp with {n_on} cups, min_cups = {config.min_cups}"
        if g.kind == "single" and n_on != 1:
            return f"single grasp with {n_on} cups"
        if tree is None:
            return "a grasp without affordable points"
        dist, _ = tree.query(g.cup_centers[g.active])
        # Multi cups passed the normal check within the contact tolerance; a single cup sits
        # on its goal (a point, or with the contact stage its fitted plane). "A few mm" is the
        # floor, as a surface fit may sit that far from the nearest sample.
        tol = max(config.contact_tolerance, MAX_CUP_OFFSET_M)
        if dist.max() > tol + 1e-9:
            return f"{g.kind} grasp: active cup {dist.max() * 1000:.3f} mm from any point"
    return ""


# -- the case families ----------------------------------------------------------------------


def api_case(rng: np.random.Generator) -> tuple[str, str]:
    from planner import MulticupError, Scene, plan

    try:
        lo = 40 if rng.random() < 0.7 else 1  # most big enough for two cups, some degenerate
        h, w = int(rng.integers(lo, 81)), int(rng.integers(lo, 101))
        depth = _depth(rng, h, w)
        K = _intrinsics(rng, h, w, float(np.median(np.abs(depth[np.isfinite(depth)]))))
        aff = _affordance(rng, h, w)
        gripper = _gripper(rng)
        config = _config(rng)
        cost, pose = _cost(rng), _pose(rng)
        scene = Scene.from_arrays(depth, K, aff, cup_radius=gripper.cup_radius)
        result = plan(scene, gripper, config, tcp_pose=pose, trajectory_cost=cost)
    except MulticupError as exc:
        return "project_error", type(exc).__name__
    wrong = check_result(result, gripper, config)
    return ("wrong", wrong) if wrong else ("ok", result.kind or "none")


def _valid_npz(rng: np.random.Generator, path: Path) -> None:
    from planner import Scene

    h, w = int(rng.integers(8, 40)), int(rng.integers(8, 40))
    Scene.from_arrays(
        _clean_depth(rng, h, w),
        np.array([[500.0, 0, w / 2], [0, 500.0, h / 2], [0, 0, 1]]),
        np.full((h, w), 0.9, np.float32),
    ).save(path)


def _corrupt(rng: np.random.Generator, data: bytes) -> bytes:
    kind = rng.choice(["truncate", "flip", "zero", "junk", "empty", "append"])
    b = bytearray(data)
    if kind == "truncate" and b:
        return bytes(b[: int(rng.integers(0, len(b)))])
    if kind == "flip" and b:
        for i in rng.integers(0, len(b), int(rng.integers(1, 8))):
            b[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == "zero" and b:
        i = int(rng.integers(0, len(b)))
        b[i : i + int(rng.integers(1, 64))] = bytes(min(64, len(b) - i))
        return bytes(b)
    if kind == "junk":
        return rng.bytes(int(rng.integers(1, 512)))
    if kind == "empty":
        return b""
    return bytes(b) + rng.bytes(int(rng.integers(1, 64)))


def _toml_text(rng: np.random.Generator) -> bytes:
    kind = rng.choice(["nonutf8", "deep", "gripper", "config", "junk"])
    if kind == "nonutf8":
        return b'name = "\xff\xfe"\n' + rng.bytes(16)
    if kind == "deep":
        return b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n"
    if kind == "gripper":
        x = rng.choice(
            ["1e400", "nan", "inf", "0.025", "true", '"a"', "1e300", "99999999999999999999"]
        )
        r = rng.choice(["0.01", "-1", "nan", "inf", "1e400", '"r"'])
        return (
            f"cup_radius_m = {r}\nstroke = {rng.choice(['0.008', 'nan', '-1', '1.0'])}\n"
            f"[[cups]]\nposition_m = [{x}, 0.0, 0.0]\n"
            "[[cups]]\nposition_m = [-0.025, 0.0, 0.0]\n"
        ).encode()
    if kind == "config":
        name = rng.choice(sorted(CONFIG_SANE))
        v = rng.choice(["nan", "inf", "-inf", "1e400", "99999999999999999999", "-1", '"x"', "[]"])
        return f"[planner]\n{name} = {v}\n".encode()
    return rng.bytes(int(rng.integers(1, 256)))


def file_case(rng: np.random.Generator, tmp: Path) -> tuple[str, str]:
    from planner import Gripper, MulticupError, Scene, load_config
    from planner.sources.files import load_suction_fcn, read_png
    from planner.sources.resolve import read_upload

    kind = str(rng.choice(["npz", "toml_gripper", "toml_config", "png", "suction_fcn", "upload"]))
    try:
        if kind == "npz":
            _valid_npz(rng, tmp / "s.npz")
            (tmp / "s.npz").write_bytes(_corrupt(rng, (tmp / "s.npz").read_bytes()))
            Scene.load(tmp / "s.npz")
        elif kind in ("toml_gripper", "toml_config"):
            p = tmp / "f.toml"
            p.write_bytes(_toml_text(rng))
            Gripper.load(p) if kind == "toml_gripper" else load_config(p)
        elif kind == "png":
            from PIL import Image

            Image.fromarray(rng.integers(0, 65535, (20, 30)).astype(np.uint16)).save(tmp / "d.png")
            (tmp / "d.png").write_bytes(_corrupt(rng, (tmp / "d.png").read_bytes()))
            read_png(tmp / "d.png")
        elif kind == "suction_fcn":
            folder = _suction_fcn_folder(rng, tmp / "fcn")
            load_suction_fcn(folder)
        else:
            _valid_npz(rng, tmp / "u.npz")
            data = (tmp / "u.npz").read_bytes()
            name = str(rng.choice(["u.npz", "u.zip", "u.txt"]))
            if name == "u.zip":
                buf = io.BytesIO()
                with zipfile.ZipFile(buf, "w") as z:
                    z.writestr("scene/test-image.depth.png", rng.bytes(40))
                data = buf.getvalue()
            read_upload(name, _corrupt(rng, data) if rng.random() < 0.8 else data)
    except MulticupError as exc:
        return "project_error", f"{kind}: {type(exc).__name__}"
    return "ok", kind


def _suction_fcn_folder(rng: np.random.Generator, root: Path) -> Path:
    """A small Suction FCN folder with one of its files (or shapes) broken."""
    import h5py
    from PIL import Image

    from planner.sources.files import SUCTION_FCN_FILES

    root.mkdir(exist_ok=True)
    h, w = 24, 32
    Image.fromarray(np.full((h, w, 3), 120, np.uint8)).save(root / "test-image.color.png")
    Image.fromarray(np.full((h, w), 7000, np.uint16)).save(root / "test-image.depth.png")
    Image.fromarray(np.full((h, w, 3), 100, np.uint8)).save(root / "test-background.color.png")
    bg_shape = (h, w) if rng.random() < 0.8 else (h + 2, w)
    Image.fromarray(np.full(bg_shape, 7500, np.uint16)).save(root / "test-background.depth.png")
    (root / "test-camera-intrinsics.txt").write_text(
        str(
            rng.choice(
                ["500 0 16\n0 500 12\n0 0 1\n", "500 0\n0 500 12\n", "nan 0 16\n0 500 12\n0 0 1\n"]
            )
        )
    )
    with h5py.File(root / "test-results.h5", "w") as f:
        shape = [(1, 3, 6, 8), (1, 3, 0, 8), (3, 6, 8), (1, 2, 6, 8)][int(rng.integers(0, 4))]
        f["results"] = rng.uniform(0, 1, shape).astype(np.float32)
    victim = root / SUCTION_FCN_FILES[int(rng.integers(0, len(SUCTION_FCN_FILES)))]
    if rng.random() < 0.6:
        victim.write_bytes(_corrupt(rng, victim.read_bytes()))
    return root


def cli_case(rng: np.random.Generator, tmp: Path) -> tuple[str, str]:
    """``multicup plan`` in-process: exit 0/1 with strict JSON, or 2; 3 is a crash."""
    from console.cli import main

    scene = tmp / "c.npz"
    _valid_npz(rng, scene)
    if rng.random() < 0.3:
        scene.write_bytes(_corrupt(rng, scene.read_bytes()))
    argv = ["plan", "--scene", str(scene), "--json"]
    if rng.random() < 0.3:
        (tmp / "g.toml").write_bytes(_toml_text(rng))
        argv += ["--gripper", str(tmp / "g.toml")]
    elif rng.random() < 0.5:
        argv += ["--gripper", str(rng.choice(["two_cup", "four_cup", "nine_cup"]))]
    if rng.random() < 0.3:
        (tmp / "p.toml").write_bytes(_toml_text(rng))
        argv += ["--config", str(tmp / "p.toml")]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    if code == 3:
        return "crash", "exit 3: " + err.getvalue().strip()[-300:]
    if code == 2:
        return "project_error", "cli exit 2"
    try:
        json.loads(out.getvalue(), parse_constant=_no_constant)
    except ValueError as exc:
        return "wrong", f"cli exit {code} with non-JSON output: {exc}"
    return "ok", f"cli exit {code}"


def _no_constant(name: str) -> Any:
    raise ValueError(f"non-JSON constant {name}")


FAMILIES = ["api"] * 7 + ["file"] * 2 + ["cli"]


def run_case(seed: int, index: int, tmp: Path) -> tuple[str, str, str]:
    """(family, outcome, detail) of case ``index``; any non-project exception is a crash."""
    family = FAMILIES[index % len(FAMILIES)]
    rng = np.random.default_rng([seed, index])
    try:
        if family == "api":
            outcome, detail = api_case(rng)
        elif family == "file":
            outcome, detail = file_case(rng, tmp)
        else:
            outcome, detail = cli_case(rng, tmp)
    except Exception as exc:
        tb = traceback.format_exc(limit=-8)
        return family, "crash", f"{type(exc).__name__}: {exc}\n{tb}"
    return family, outcome, detail


# -- the watchdog ---------------------------------------------------------------------------


def _worker(conn: Connection, seed: int) -> None:
    with tempfile.TemporaryDirectory(prefix="multicup-fuzz-") as tmp_name:
        tmp = Path(tmp_name)
        while True:
            index = conn.recv()
            if index is None:
                return
            conn.send((index, *run_case(seed, index, tmp)))


class Watchdog:
    """Runs cases in a worker process; a case over ``timeout`` seconds kills the worker."""

    def __init__(self, seed: int, timeout: float) -> None:
        self.seed, self.timeout = seed, timeout
        self.ctx = mp.get_context("spawn")
        self._start()

    def _start(self) -> None:
        self.conn, child = self.ctx.Pipe()
        self.proc = self.ctx.Process(target=_worker, args=(child, self.seed), daemon=True)
        self.proc.start()

    def run(self, index: int) -> tuple[str, str, str]:
        self.conn.send(index)
        # The first case of a fresh worker also pays for the imports.
        if self.conn.poll(self.timeout + 30):
            try:
                _, family, outcome, detail = self.conn.recv()
                return family, outcome, detail
            except EOFError:
                self._start()
                return FAMILIES[index % len(FAMILIES)], "crash", "worker died (EOF)"
        self.proc.kill()
        self.proc.join()
        self._start()
        return FAMILIES[index % len(FAMILIES)], "hang", f"over {self.timeout} s"

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join(5)


def subprocess_sample(n: int, seed: int) -> Counter[str]:
    """A few cases through the installed ``multicup`` entry point (exit codes only)."""
    import subprocess

    exe = Path(sys.executable).parent / "multicup"
    counts: Counter[str] = Counter()
    rng = np.random.default_rng([seed, 99])
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for k in range(n):
            _valid_npz(rng, tmp / "s.npz")
            if k % 2:
                (tmp / "s.npz").write_bytes(_corrupt(rng, (tmp / "s.npz").read_bytes()))
            r = subprocess.run(
                [str(exe), "plan", "--scene", str(tmp / "s.npz"), "--json"],
                capture_output=True,
                text=True,
                timeout=120,
                check=False,
            )
            if r.returncode == 3 or (r.returncode not in (0, 1, 2)):
                counts["crash"] += 1
            elif r.returncode == 2:
                counts["project_error"] += 1
            else:
                try:
                    json.loads(r.stdout, parse_constant=_no_constant)
                    counts["ok"] += 1
                except ValueError:
                    counts["wrong"] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per case")
    ap.add_argument("--subprocess", type=int, default=6, help="cases through the entry point")
    ap.add_argument("--show", type=int, default=5, help="failures printed in full")
    args = ap.parse_args(argv)
    dog = Watchdog(args.seed, args.timeout)
    totals: Counter[str] = Counter()
    by_family: dict[str, Counter[str]] = {}
    failures: list[tuple[int, str, str, str]] = []
    kinds: Counter[str] = Counter()
    t0 = time.perf_counter()
    try:
        for i in range(args.cases):
            family, outcome, detail = dog.run(i)
            totals[outcome] += 1
            by_family.setdefault(family, Counter())[outcome] += 1
            if outcome == "ok":
                kinds[f"{family}: {detail}"] += 1
            if outcome in ("crash", "hang", "wrong"):
                failures.append((i, family, outcome, detail))
            if (i + 1) % 1000 == 0:
                print(
                    f"{i + 1} cases, {time.perf_counter() - t0:.0f} s: {dict(totals)}", flush=True
                )
    finally:
        dog.close()
    sub = subprocess_sample(args.subprocess, args.seed) if args.subprocess else Counter()
    print(f"\n{args.cases} cases in {time.perf_counter() - t0:.0f} s (seed {args.seed})")
    print("outcome        " + " ".join(f"{o:>14s}" for o in OUTCOMES))
    for family, c in sorted(by_family.items()):
        print(f"{family:<14s} " + " ".join(f"{c[o]:>14d}" for o in OUTCOMES))
    print(f"{'total':<14s} " + " ".join(f"{totals[o]:>14d}" for o in OUTCOMES))
    if sub:
        print(f"{'entry point':<14s} " + " ".join(f"{sub[o]:>14d}" for o in OUTCOMES))
    print("ok results: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
    for i, family, outcome, detail in failures[: args.show]:
        print(f"\n--- case {i} ({family}): {outcome}\n{detail}")
    bad = sum(totals[o] for o in ("crash", "hang", "wrong")) + sum(
        sub[o] for o in ("crash", "hang", "wrong")
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
