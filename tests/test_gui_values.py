"""What a browser sends is checked against the console's own options and ranges, and refused
with what was sent and what is allowed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.screen.gui_values import GuiValueError, choice, flag, number, whole
from planner import MulticupError


def test_choice_takes_only_a_listed_string() -> None:
    assert choice("scene", "builtin:bin", ("builtin:bin", "builtin:sphere")) == "builtin:bin"
    for bad in ("/etc/passwd", "", None, 3, ["builtin:bin"]):
        with pytest.raises(GuiValueError, match=r"scene: found .*, expected one of builtin:bin"):
            choice("scene", bad, ("builtin:bin", "builtin:sphere"))
    with pytest.raises(GuiValueError, match=r"expected one of 0, 1, .*11, \.\.\.$"):
        choice("x", "y", [str(i) for i in range(20)])


def test_number_takes_a_finite_value_in_range() -> None:
    assert number("Voxel size (mm)", 5, 3.0, 12.0) == 5.0
    assert number("v", np.float32(3.0), 3.0, 12.0) == 3.0
    for bad in (math.nan, math.inf, -math.inf, 2.9, 12.5, 1e308, True, "5", None):
        with pytest.raises(GuiValueError, match=r"found .*, expected a number in \[3, 12\]"):
            number("Voxel size (mm)", bad, 3.0, 12.0)


def test_whole_takes_an_integer_in_range() -> None:
    assert whole("Grasp #", 3.0, 1, 10) == 3 and whole("Grasp #", np.int64(10), 1, 10) == 10
    for bad in (0, 11, 2.5, math.nan, 1e308, False, "3"):
        with pytest.raises(GuiValueError, match=r"Grasp #: found .*, expected a whole number"):
            whole("Grasp #", bad, 1, 10)


def test_flag_takes_only_a_bool_and_long_values_are_cut() -> None:
    assert flag("NMS", True) is True
    with pytest.raises(GuiValueError, match="expected true or false"):
        flag("NMS", 1)
    with pytest.raises(MulticupError) as info:
        choice("scene", "x" * 10_000, ("a",))
    assert len(str(info.value)) < 200
