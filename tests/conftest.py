"""Shared fixtures: the real Suction FCN scene and constructed scenes."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from planner import Gripper, Scene
from planner.sim.builtin import builtin_scene
from planner.sources.files import load_suction_fcn

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MULTICUP_SHARED", REPO.parent / "shared"))
REAL_SCENE_DIR = SHARED / "data" / "suction_fcn_demo"


@pytest.fixture(scope="session", autouse=True)
def _state_dir() -> Iterator[Path]:
    """Controllers' command records (and anything else under $MULTICUP_STATE_DIR) go to a
    fresh temporary folder for the test run, never the user's home."""
    old = os.environ.get("MULTICUP_STATE_DIR")
    with tempfile.TemporaryDirectory(prefix="multicup-state-") as tmp:
        os.environ["MULTICUP_STATE_DIR"] = tmp
        try:
            yield Path(tmp)
        finally:
            if old is None:
                os.environ.pop("MULTICUP_STATE_DIR", None)
            else:
                os.environ["MULTICUP_STATE_DIR"] = old


@pytest.fixture(scope="session")
def real_dir() -> Path:
    assert REAL_SCENE_DIR.is_dir(), (
        f"the real Suction FCN scene is expected at {REAL_SCENE_DIR} (set MULTICUP_SHARED)"
    )
    return REAL_SCENE_DIR


@pytest.fixture(scope="session")
def real_scene(real_dir: Path) -> Scene:
    return load_suction_fcn(real_dir)


@pytest.fixture(scope="session")
def two_cup() -> Gripper:
    return Gripper.load("two_cup")


@pytest.fixture(scope="session")
def four_cup() -> Gripper:
    return Gripper.load("four_cup")


@pytest.fixture(scope="session")
def array_4x4() -> Gripper:
    return Gripper.load("array_4x4")


@pytest.fixture(scope="session")
def scenes() -> dict[str, Scene]:
    return {
        name: builtin_scene(name) for name in ("two_boxes", "large_box", "tilted_box", "sphere")
    }
