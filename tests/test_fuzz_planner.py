"""Bounded fuzzing of the planner's input surface: every case ends in a result whose
``to_dict()`` is strict JSON and whose cups touch the surface, or in a MulticupError.

The full run (10 000+ cases with a per-case watchdog) is ``bench/fuzz_planner.py``.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from planner import (
    Gripper,
    InputFileError,
    MulticupError,
    PlannerConfig,
    PlanResult,
    Scene,
    load_config,
    plan,
)
from planner.sim.sensor_faults import with_fault
from planner.sources.files import read_png
from planner.sources.resolve import read_upload

settings.register_profile(
    "planner-fuzz",
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
FUZZ = settings.get_profile("planner-fuzz")

NASTY = [np.nan, np.inf, -np.inf, -1.0, 0.0, 1e-12, 1e300, -1e300]
SINS = ["none", "spikes", "nan", "inf", "zeros", "negative", "huge", "flat"]


def _depth(seed: int, h: int, w: int, sin: str) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = np.full((h, w), 0.7)
    d[h // 4 : 3 * h // 4 + 1, w // 5 : w // 2 + 1] -= 0.05  # one box, the floor beside it
    d += rng.normal(0, 0.0005, d.shape)
    return with_fault(d, sin, rng, max(1, d.size // 30))


def assert_sound(result: PlanResult, gripper: Gripper, config: PlannerConfig) -> None:
    """Strict JSON, bound to the gripper, every active cup on the affordable surface, every
    approach within theta_max_deg of the optical axis."""
    json.dumps(result.to_dict(), allow_nan=False)
    assert result.gripper is gripper
    pts = result.artifacts.points.points
    cos_max = np.cos(np.radians(config.theta_max_deg))
    for g in result.grasps[:5]:
        assert g.gripper_digest == gripper.digest
        assert np.isfinite(g.position).all() and np.isfinite(g.rotation).all()
        assert g.rotation[2, 2] >= cos_max - 1e-9
        assert g.active.sum() >= (config.min_cups if g.kind == "multi" else 1)
        dist, _ = cKDTree(pts).query(g.cup_centers[g.active])
        assert dist.max() <= max(config.contact_tolerance, 0.003) + 1e-9


K_CHOICES = {
    "ok": np.array([[700.0, 0, 32], [0, 700.0, 24], [0, 0, 1]]),
    "zeros": np.zeros((3, 3)),
    "nan": np.array([[700.0, 0, np.nan], [0, 700.0, 24], [0, 0, 1]]),
    "tiny": np.array([[1e-5, 0, 32], [0, 1e-5, 24], [0, 0, 1]]),
    "huge": np.array([[1e200, 0, 32], [0, 1e200, 24], [0, 0, 1]]),
    "negative": np.array([[-700.0, 0, 32], [0, 700.0, 24], [0, 0, 1]]),
}


@FUZZ
@given(
    seed=st.integers(0, 2**16),
    hw=st.tuples(st.integers(1, 60), st.integers(1, 80)),
    sin=st.sampled_from(SINS),
    k=st.sampled_from(sorted(K_CHOICES)),
    aff=st.one_of(st.floats(0, 1), st.sampled_from(NASTY), st.just("analytic")),
    gripper=st.sampled_from(["two_cup", "four_cup", "far", "inf", "huge_radius", "stroke"]),
    field=st.sampled_from(["voxel_size", "normal_tol_deg", "contact_tol", "min_cups", "none"]),
    value=st.one_of(st.sampled_from(NASTY + [10**400, True]), st.floats(0.001, 0.02)),
    cost=st.sampled_from(["none", "nan", "inf", "shape"]),
)
def test_plan_returns_a_sound_result_or_a_project_error(  # type: ignore[no-untyped-def]
    seed, hw, sin, k, aff, gripper, field, value, cost
) -> None:
    h, w = hw
    try:
        depth = _depth(seed, h, w, sin)
        affordance = aff if isinstance(aff, str) else np.full((h, w), aff)
        if gripper in ("two_cup", "four_cup"):
            g = Gripper.load(gripper)
        else:
            pos = np.array([[0.025, 0, 0], [-0.025, 0, 0]])
            radius, stroke = 0.01, 0.008
            if gripper == "far":
                pos[0, 0] = 1e300
            elif gripper == "inf":
                pos[1, 1] = np.inf
            elif gripper == "huge_radius":
                radius = 1e300
            else:
                stroke = np.nan
            g = Gripper("fuzz", pos, radius, (), stroke)
        config = PlannerConfig() if field == "none" else PlannerConfig(**{field: value})
        costs = {
            "none": None,
            "nan": lambda p, r: np.full(len(p), np.nan),
            "inf": lambda p, r: np.full(len(p), np.inf),
            "shape": lambda p, r: np.zeros(1),
        }
        scene = Scene.from_arrays(depth, K_CHOICES[k], affordance)
        result = plan(scene, g, config, trajectory_cost=costs[cost])
    except MulticupError:
        return
    assert_sound(result, g, config)


def test_spiky_scene_plans_a_sound_multi_grasp(two_cup: Gripper) -> None:
    """The fuzz cases above mostly end in errors; this one must plan, spikes and all."""
    d = _depth(3, 150, 200, "spikes")
    K = np.array([[500.0, 0, 100], [0, 500.0, 75], [0, 0, 1]])
    r = plan(Scene.from_arrays(d, K, np.full(d.shape, 0.9)), two_cup)
    assert r.best is not None
    assert_sound(r, two_cup, PlannerConfig())


def _corrupt(data: bytes, how: str, at: float) -> bytes:
    i = int(at * max(len(data) - 1, 0))
    if how == "truncate":
        return data[:i]
    if how == "flip":
        b = bytearray(data)
        if b:
            b[i] ^= 0xFF
        return bytes(b)
    if how == "zero":
        return data[:i] + bytes(min(32, len(data) - i)) + data[i + 32 :]
    return data + b"\x00junk"


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    from PIL import Image

    tmp = tmp_path_factory.mktemp("fuzz")
    d = _depth(0, 20, 30, "none")
    Scene.from_arrays(d, K_CHOICES["ok"], np.full(d.shape, 0.9, np.float32), name="fuzz").save(
        tmp / "s.npz"
    )
    Image.fromarray(np.full((20, 30), 7000, np.uint16)).save(tmp / "d.png")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.write(tmp / "d.png", "scene/test-image.depth.png")
    return {
        "npz": (tmp / "s.npz").read_bytes(),
        "png": (tmp / "d.png").read_bytes(),
        "zip": buf.getvalue(),
        "toml": b'name = "g"\ncup_radius_m = 0.01\n[[cups]]\nposition_m = [0.02, 0.0, 0.0]\n'
        b"[[cups]]\nposition_m = [-0.02, 0.0, 0.0]\n",
    }


@FUZZ
@given(
    kind=st.sampled_from(["npz", "png", "zip", "toml"]),
    how=st.sampled_from(["truncate", "flip", "zero", "append"]),
    at=st.floats(0, 1),
)
def test_corrupt_files_raise_the_project_error(  # type: ignore[no-untyped-def]
    files, tmp_path_factory, kind, how, at
) -> None:
    tmp: Path = tmp_path_factory.mktemp("corrupt")
    data = _corrupt(files[kind], how, at)
    path = tmp / f"f.{kind}"
    path.write_bytes(data)
    try:
        if kind == "npz":
            Scene.load(path)
            read_upload("f.npz", data)
        elif kind == "png":
            read_png(path)
        elif kind == "zip":
            read_upload("f.zip", data)
        else:
            Gripper.load(path)
            load_config(path)
    except MulticupError as exc:
        # The message names the file (or upload) so that an operator knows what to fix.
        assert "f." in str(exc) or "config" in str(exc) or "gripper" in str(exc)


@pytest.mark.parametrize(
    "data",
    [b'name = "\xff\xfe"\n', b"a = " + b"[" * 3000 + b"]" * 3000, b"x = 1e400"],
)
def test_toml_that_is_not_utf8_or_too_deep(tmp_path: Path, data: bytes) -> None:
    p = tmp_path / "bad.toml"
    p.write_bytes(data)
    with pytest.raises(MulticupError, match=r"bad\.toml"):
        load_config(p)


def test_upload_of_a_corrupt_zip_names_the_upload() -> None:
    with pytest.raises(InputFileError, match=r"upload 'x\.zip': not a readable zip"):
        read_upload("x.zip", b"PK\x03\x04 truncated")
