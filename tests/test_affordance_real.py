"""The learned map's agreement with Suction FCN on the real scene (planner/learn/real.py)."""

from __future__ import annotations

import numpy as np

from planner import Scene
from planner.learn.real import FCN_THRESHOLD, grasp_in_fcn, real_scene_agreement


def test_the_fcn_map_agrees_with_itself_and_its_complement_does_not(real_scene: Scene) -> None:
    fcn = real_scene.affordance
    same = grasp_in_fcn(real_scene, fcn, "two_cup", "fcn")
    assert same.kind == "multi" and same.grasps >= 1
    assert same.active_in_fcn == same.active and same.first_all_in_fcn == 1
    # Graspable only where Suction FCN says no: no grasp can put every cup on its yes.
    negative = np.where((fcn > 0.05) & (fcn < 0.3), 0.9, 0.0).astype(np.float32)
    other = grasp_in_fcn(real_scene, negative, "two_cup", "negative")
    assert other.grasps >= 1 and other.active_in_fcn == 0 and other.first_all_in_fcn == 0
    agree = real_scene_agreement(real_scene, fcn)
    assert agree.top50_in_fcn == agree.fcn_top50_in_fcn == 1.0
    assert real_scene_agreement(real_scene, negative).top50_in_fcn == 0.0
    assert 0 < agree.fcn_positive < 1
    assert agree.fcn_positive == np.mean(fcn[real_scene.depth > 0] >= FCN_THRESHOLD)
