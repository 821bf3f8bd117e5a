from pathlib import Path

import numpy as np
import pytest

from planner import ConfigError, Gripper, GripperError, InputFileError, MulticupError
from planner.gripper import preset_names


def test_presets_match_the_spec() -> None:
    assert {"two_cup", "four_cup", "array_4x4"} <= set(preset_names())
    two = Gripper.load("two_cup")
    assert two.n_cups == 2 and two.cup_radius == pytest.approx(0.010)
    assert sorted(np.abs(two.cup_positions[:, 0]).tolist()) == pytest.approx([0.025, 0.025])
    four = Gripper.load("four_cup")
    assert four.n_cups == 4
    assert np.allclose(np.abs(four.cup_positions[:, :2]), 0.025)
    arr = Gripper.load("array_4x4")
    assert arr.n_cups == 16 and arr.cup_radius == pytest.approx(0.008)
    xs = np.unique(np.round(arr.cup_positions[:, 0], 6))
    assert np.allclose(np.diff(xs), 0.040)
    assert len(set(arr.valve_channels)) == 16


def test_load_from_file_and_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\ncup_radius_m = 0.012\n'
        "[[cups]]\nposition_m = [0.03, 0.0, 0.0]\nvalve_channel = 7\n"
        "[[cups]]\nposition_m = [-0.03, 0.0, 0.0]\nvalve_channel = 3\n"
    )
    g = Gripper.load(path)
    assert g.name == "mine" and g.valve_channels == (7, 3)
    again = Gripper.from_dict(g.to_dict())
    assert np.array_equal(again.cup_positions, g.cup_positions)


def test_unknown_preset_lists_the_presets() -> None:
    with pytest.raises(GripperError, match="two_cup") as exc:
        Gripper.load("three_cup")
    assert isinstance(exc.value, MulticupError)


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="not found"):
        Gripper.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n[[cups]")
    with pytest.raises(ConfigError, match="malformed TOML"):
        Gripper.load(bad)
    nocups = tmp_path / "nocups.toml"
    nocups.write_text("cup_radius_m = 0.01\n")
    with pytest.raises(GripperError, match="cups"):
        Gripper.load(nocups)


@pytest.mark.parametrize(
    ("positions", "radius", "channels", "match"),
    [
        ([[0.0, 0.0, 0.01]], 0.01, (), "z = 0"),
        ([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0]], 0.01, (), "overlap"),
        ([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]], -1.0, (), "cup_radius"),
        ([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]], 0.01, (1, 1), "valve_channels"),
        ([[np.nan, 0.0, 0.0]], 0.01, (), "non-finite"),
    ],
)
def test_bad_grippers_are_refused(positions, radius, channels, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GripperError, match=match):
        Gripper("bad", np.array(positions), radius, channels)
