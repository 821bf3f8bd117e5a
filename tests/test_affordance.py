import numpy as np

from planner import Scene
from planner.affordance.analytic import analytic_affordance
from planner.sim.primitives import Box, Sphere, render


def test_flat_tops_seal_edges_and_curves_do_not() -> None:
    s = render(
        [Box((-0.06, 0.0, 0.75), (0.08, 0.08, 0.10)), Sphere((0.07, 0.0, 0.78), 0.02)],
        affordance="analytic",
    )
    a = s.affordance
    assert a.min() >= 0 and a.max() <= 1
    ids = s.truth["object_id"]
    box = ids == 1
    ball = ids == 2
    assert np.percentile(a[box], 75) > 0.9  # the box top seals
    assert np.median(a[ball]) < 0.5  # a 40 mm ball does not hold a 20 mm cup
    assert a[ids == 0].max() == 0  # the floor is masked out as background
    # The box's silhouette edge: a cup there would overhang the edge.
    rows, cols = np.nonzero(box)
    edge = (rows.min(), int(np.median(cols)))
    assert a[edge] < 0.2


def test_missing_readings_and_mask() -> None:
    K = np.array([[600.0, 0, 40], [0, 600.0, 30], [0, 0, 1]])
    d = np.full((60, 80), 0.6, np.float32)
    d[25:35, 35:45] = 0.0
    a = analytic_affordance(d, K, cup_radius=0.01)
    assert a[30, 40] == 0 and a[30, 30] < 0.5 and a[47, 15] > 0.9
    m = np.zeros_like(d, bool)
    m[:, :40] = True
    assert analytic_affordance(d, K, mask=m)[:, 40:].max() == 0


def test_scene_from_arrays_accepts_analytic() -> None:
    K = np.array([[600.0, 0, 40], [0, 600.0, 30], [0, 0, 1]])
    d = np.full((60, 80), 0.6, np.float32)
    s = Scene.from_arrays(d, K, "analytic")
    assert s.affordance[30, 40] > 0.9


def test_footprint_is_sized_at_each_pixels_own_depth() -> None:
    """A cup 7 mm from the edge of a 30 mm top 40 cm away overhangs it (a 10 mm cup), though
    at the floor's depth, which most pixels show, its footprint would fit."""
    K = np.array([[600.0, 0, 80], [0, 600.0, 60], [0, 0, 1]])
    d = np.full((120, 160), 0.8, np.float32)
    d[38:83, 58:103] = 0.4  # 45 px = 30 mm at 0.4 m
    a = analytic_affordance(d, K, cup_radius=0.01)
    assert a[60, 80] > 0.9  # the top's centre
    assert a[60, 58 + 10] < 0.5  # 7 mm from its edge


def test_approach_tilt_lowers_the_seal() -> None:
    K = np.array([[600.0, 0, 40], [0, 600.0, 30], [0, 0, 1]])
    d = np.full((60, 80), 0.6, np.float32)
    t = np.radians(30)
    along = analytic_affordance(d, K, approach=np.array([0.0, 0.0, 1.0]))[30, 40]
    tilted = analytic_affordance(d, K, approach=np.array([np.sin(t), 0.0, np.cos(t)]))[30, 40]
    assert along > 0.9 and tilted < 0.2  # the lip would sink 5.8 mm into the face


def test_core_does_not_import_the_simulation() -> None:
    import subprocess
    import sys

    code = (
        "import sys, planner, planner.affordance.analytic, planner.geometry.seal, planner.scene;"
        "print(sorted(m for m in sys.modules if m.startswith('planner.sim')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_readings_of_millimetres_bound_the_footprint_and_its_smoothing() -> None:
    """Issue #33: a (86, 132) depth image of 3 mm readings at the largest accepted focal length
    made the cup's footprint 3.3 million pixels wide and the normals' Gaussian, sized from it,
    asked scipy for gigabytes. The footprint is capped at the image's side (no cup fits: every
    score is 0) and the estimate returns at once."""
    import time

    from planner import Gripper, plan
    from planner.geometry.seal import window_px
    from planner.geometry.validation import FOCAL_RANGE_PX

    f = FOCAL_RANGE_PX[1]
    K = np.array([[f, 0, 66], [0, f, 43], [0, 0, 1]])
    rng = np.random.default_rng(33)
    d = (0.003 + rng.uniform(0, 0.002, (86, 132))).astype(np.float32)
    assert window_px(0.01, K, d).max() == 132
    t0 = time.perf_counter()
    a = analytic_affordance(d, K, cup_radius=0.01)
    assert a.shape == d.shape and a.max() == 0.0
    gripper = Gripper.load("two_cup")
    result = plan(Scene.from_arrays(d, K, "analytic", cup_radius=gripper.cup_radius), gripper)
    assert result.kind is None and "no affordable point" in result.reason
    assert time.perf_counter() - t0 < 10.0
