import numpy as np

from planner import Scene
from planner.affordance import analytic_affordance
from planner.scenes import Box, Sphere, render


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
