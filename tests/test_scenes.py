import numpy as np
import pytest

from planner import InputFileError
from planner.scenes import BUILTIN_SCENES, Box, builtin_scene, render


def test_render_depth_ids_and_normals() -> None:
    s = render([Box((0.0, 0.0, 0.75), (0.1, 0.1, 0.1))], width=160, height=120)
    h, w = s.shape
    assert (h, w) == (120, 160)
    assert s.depth[h // 2, w // 2] == pytest.approx(0.70, abs=1e-4)  # the box top
    assert s.depth[2, 2] == pytest.approx(0.8, abs=1e-4)  # the floor (depth is z, not range)
    ids = s.truth["object_id"]
    assert ids[h // 2, w // 2] == 1 and ids[2, 2] == 0
    assert np.allclose(s.truth["normals"][h // 2, w // 2], [0, 0, -1], atol=1e-5)
    assert s.affordance[h // 2, w // 2] == pytest.approx(1.0)
    assert s.affordance[2, 2] == 0


def test_builtin_scenes() -> None:
    for name in BUILTIN_SCENES:
        s = builtin_scene(name)
        assert s.name == name and s.affordance.max() > 0.5
    with pytest.raises(InputFileError, match="two_boxes"):
        builtin_scene("nope")
