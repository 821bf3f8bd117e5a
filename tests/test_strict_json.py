"""The plan's JSON text by orjson (planner/strict_json.py) reads back as to_dict() makes it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner import Gripper, PlannerConfig, Scene, plan, strict_json


def test_strict_json_writes_numpy_and_non_finite_values_as_to_dict_does() -> None:
    value = {
        "f32": np.float32(0.1),
        "arr32": np.array([0.1, np.nan], np.float32),
        "i64": np.int64(7),
        "flag": np.bool_(True),
        "mask": np.array([True, False]),
        "inf": float("inf"),
        "nan": np.float64("nan"),
        "tuple": (1, 2.5),
        3: "int key",
    }
    back = strict_json.loads(strict_json.dumps(value))
    assert back == {
        "f32": float(np.float32(0.1)),  # widened to float64, not re-rounded to "0.1"
        "arr32": [float(np.float32(0.1)), None],
        "i64": 7,
        "flag": True,
        "mask": [True, False],
        "inf": None,
        "nan": None,
        "tuple": [1, 2.5],
        "3": "int key",
    }
    with pytest.raises(TypeError, match="not JSON"):
        strict_json.dumps({"x": object()})
    with pytest.raises(ValueError):
        strict_json.loads(b'{"x": NaN}')


@pytest.mark.parametrize("preset", ["two_cup", "array_4x4"])
def test_plan_to_json_reads_back_as_to_dict(real_scene: Scene, preset: str) -> None:
    r = plan(real_scene, Gripper.load(preset), PlannerConfig(nms=True))
    assert r.best is not None
    text = r.to_json(max_grasps=5)
    assert json.loads(text) == r.to_dict(max_grasps=5)
    assert json.loads(text) == json.loads(json.dumps(r.to_dict(max_grasps=5), allow_nan=False))
    # Every grasp and stage the same way, numpy arrays and the trace's numpy scalars included.
    assert r.best.to_dict() == strict_json.loads(strict_json.dumps(r.best.json_fields()))
    for s in r.trace:
        assert s.to_dict() == strict_json.loads(strict_json.dumps(s.json_fields()))


def test_single_cup_and_empty_plans_to_json(scenes: dict[str, Scene], two_cup: Gripper) -> None:
    def unreachable(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        return np.full(positions.shape[0], np.inf)

    single = plan(scenes["sphere"], two_cup, trajectory_cost=unreachable)
    out = json.loads(single.to_json())
    assert out == single.to_dict()
    assert single.kind == "single" and out["trace"][-1]["detail"]["best_cost"] is None
    sphere = scenes["sphere"]
    nothing = plan(sphere.with_affordance(np.zeros(sphere.shape, np.float32)), two_cup)
    assert nothing.best is None
    assert json.loads(nothing.to_json()) == nothing.to_dict()
