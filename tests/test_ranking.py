import numpy as np
import pytest

from planner.stages.clustering import Clusters
from planner.stages.ranking import evaluate, sort_order, suppress

K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])


def two_objects() -> Clusters:
    """Labels 1 (left half) and 2 (right half) of a 100x100 image; distance grows with |u - c|."""
    labels = np.zeros((100, 100), np.int32)
    labels[:, :50] = 1
    labels[:, 50:] = 2
    u = np.arange(100)
    dist = np.where(u < 50, np.abs(u - 25) / 25, np.abs(u - 75) / 25).astype(np.float32)
    distance = np.tile(np.minimum(dist, 1), (100, 1))
    axis = np.array([[0, 0, 0], [0, 1.0, 0], [1.0, 0, 0]])
    return Clusters(labels, distance, axis, np.zeros((3, 3)), np.array([0, 5000, 5000]))


def at_pixel(u: float, v: float, z: float = 1.0) -> np.ndarray:
    return np.array([(u - 50) / 100 * z, (v - 50) / 100 * z, z])


def test_two_objects_at_their_centres() -> None:
    centers = np.array([[at_pixel(25, 50), at_pixel(75, 50)]])
    n_obj, s = evaluate(centers, np.ones((1, 2), bool), two_objects(), K)
    assert n_obj.tolist() == [2]
    assert s[0].tolist() == [1.0, 1.0, 0.0]  # J_o is 0: no cluster holds two cups


def test_one_object_two_cups_along_its_axis() -> None:
    c = two_objects()
    along = np.array([[at_pixel(25, 40), at_pixel(25, 60)]])  # along y, the axis of label 1
    across = np.array([[at_pixel(15, 50), at_pixel(35, 50)]])
    n1, s1 = evaluate(along, np.ones((1, 2), bool), c, K)
    n2, s2 = evaluate(across, np.ones((1, 2), bool), c, K)
    assert n1.tolist() == [1] and n2.tolist() == [1]
    assert s1[0, 2] > 0.999 and s2[0, 2] < 1e-6
    assert s1[0, 0] == 1.0 and s2[0, 0] == 1.0  # both means sit on the centroid column


def test_off_centre_and_inactive_cups() -> None:
    c = two_objects()
    centers = np.array([[at_pixel(45, 50), at_pixel(75, 50)]])
    _, s = evaluate(centers, np.ones((1, 2), bool), c, K)
    d = np.array([20 / 25, 0.0])
    assert np.allclose(s[0, :2], [1 - d.mean(), 1 - d.var()])
    n_obj, s_single = evaluate(centers, np.array([[False, True]]), c, K)
    assert n_obj.tolist() == [1] and s_single[0, 0] == 1.0


def test_cups_off_every_cluster_hold_nothing() -> None:
    c = two_objects()
    centers = np.array([[at_pixel(-40, 50), at_pixel(-30, 50)]])  # projects outside the image
    n_obj, s = evaluate(centers, np.ones((1, 2), bool), c, K)
    assert n_obj.tolist() == [0] and s[0].tolist() == [0.0, 0.0, 0.0]


def test_two_level_sort_with_tie_break() -> None:
    n_obj = np.array([1, 2, 2, 1, 2])
    score = np.array([2.9, 1.90, 1.99, 2.0, 1.50])
    err = np.array([0.0, 1.0, 9.0, 0.0, 0.0])
    order = sort_order(n_obj, score, err, tie_tol=0.05)
    # n_obj 2 first; 1.99 and 1.90 are not within 0.05, so J decides; then 1.50; then n_obj 1.
    assert order.tolist() == [2, 1, 4, 0, 3]
    tied = sort_order(n_obj, np.array([2.9, 1.97, 1.99, 2.0, 1.5]), err, tie_tol=0.05)
    assert tied.tolist()[:2] == [1, 2]  # within 0.05: the squarer approach wins


def test_suppression_folds_near_duplicates() -> None:
    pos = np.array([[0, 0, 0], [0.005, 0, 0], [0.05, 0, 0], [0.002, 0, 0]], float)
    rot = np.stack([np.eye(3)] * 4)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    rot[3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]  # near in space but turned 30 degrees
    kept = suppress(np.arange(4), pos, rot, 0.01, 10.0)
    assert kept.tolist() == [0, 2, 3]


def test_compiled_suppression_keeps_what_the_kd_tree_loop_keeps(real_scene, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The compiled NMS folds exactly as the reference loop over KD-tree ball queries, on the
    real scene's lattice poses (whose distances and angles sit on the thresholds) and on
    random poses."""
    import planner.stages.ranking as ranking
    from planner import Gripper, PlannerConfig, plan
    from planner.stages.orientations import rotation

    r = plan(real_scene, Gripper.load("four_cup"), PlannerConfig(contact=False))
    assert r.ranked is not None
    rng = np.random.default_rng(3)
    k = 400
    cases = [(r.ranked.positions, r.ranked.rotations, np.arange(r.ranked.count))]
    rots = rotation(rng.uniform(0, 0.4, k), rng.uniform(0, 0.4, k), rng.uniform(0, 0.4, k))
    cases.append((rng.uniform(-0.03, 0.03, (k, 3)), rots, rng.permutation(k)))
    for pos, rot, order in cases:
        for d, a in ((0.01, 10.0), (0.005, 10.0), (0.02, 30.0)):
            fast = ranking.suppress(order, pos, rot, d, a)
            with monkeypatch.context() as m:
                m.setattr(ranking, "cube_grid", lambda p, c: None)
                slow = ranking.suppress(order, pos, rot, d, a)
            assert 0 < len(slow) < len(order)
            assert np.array_equal(fast, slow)


def test_evaluate_matches_a_per_candidate_reference() -> None:
    """The compiled scoring against the definitions, candidate by candidate: n_obj counts the
    distinct clusters under active cups; J_d, J_v are 1 - mean and 1 - variance of the distance
    map at each object's mean cup centre (1 off that object); J_o averages |axis . p| over
    objects under two or more cups, p their principal direction."""
    from planner.geometry.camera import project

    rng = np.random.default_rng(5)
    cl = two_objects()
    n_c, n = 300, 5
    centers = np.stack(
        [rng.uniform(-0.25, 0.25, (n_c, n)), rng.uniform(-0.2, 0.2, (n_c, n)), np.ones((n_c, n))],
        axis=-1,
    )
    active = rng.random((n_c, n)) < 0.7
    n_obj, scores = evaluate(centers, active, cl, K)

    def at(img: np.ndarray, p: np.ndarray, fill: float) -> float:
        u, v = np.rint(project(p[None], K)[0]).astype(int)
        return float(img[v, u]) if 0 <= u < 100 and 0 <= v < 100 else fill

    for c in range(n_c):
        lab = [int(at(cl.labels, centers[c, i], 0)) if active[c, i] else 0 for i in range(n)]
        objs = sorted({x for x in lab if x > 0})
        assert n_obj[c] == len(objs)
        if not objs:
            assert np.all(scores[c] == 0)
            continue
        d, jo = [], []
        for o in objs:
            pts = centers[c, [i for i in range(n) if lab[i] == o]]
            m = pts.mean(axis=0)
            d.append(at(cl.distance, m, 1.0) if at(cl.labels, m, 0) == o else 1.0)
            if len(pts) >= 2:
                p = np.linalg.eigh((pts - m).T @ (pts - m))[1][:, 2]
                jo.append(abs(float(cl.axis[o] @ p)))
        assert scores[c, 0] == pytest.approx(1 - np.mean(d), abs=1e-12)
        assert scores[c, 1] == pytest.approx(1 - np.var(d), abs=1e-12)
        assert scores[c, 2] == pytest.approx(np.mean(jo) if jo else 0.0, abs=1e-9)


def test_the_compiled_pixel_lookup_is_the_numpy_one() -> None:
    """Points in front, behind, off the image, on pixel edges (half-way rounding) and NaN."""
    from planner.stages.ranking import _lookup, _lookup_numpy

    rng = np.random.default_rng(11)
    K = np.array([[600.0, 0.5, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])
    img = rng.integers(0, 9, size=(48, 64)).astype(np.int32)
    pts = rng.uniform([-0.4, -0.3, -0.1], [0.4, 0.3, 1.0], size=(500, 2, 3))
    pts[::7, 0, 2] = np.nan
    pts[::11, 1] = [0.0, 0.0, 1e-12]
    # Exactly half-way between pixel centres: np.rint rounds half to even.
    pts[::13, 0] = [(10.5 - 320.0) / 600.0, (7.5 - 240.0) / 610.0, 1.0]
    small = np.array([[60.0, 0.0, 32.0], [0.0, 61.0, 24.0], [0.0, 0.0, 1.0]])
    for k in (K, small):
        for fill in (0.0, -1.0):
            assert np.array_equal(_lookup(img, pts, k, fill), _lookup_numpy(img, pts, k, fill))


def test_sort_order_is_the_four_key_lexsort() -> None:
    """The grouped sort (n_obj and band as one small integer) orders exactly as the plain
    lexsort of the four keys, ties in every key included."""
    rng = np.random.default_rng(5)
    for trial in range(60):
        n = int(rng.integers(1, 400))
        n_obj = rng.integers(0, 5, n)
        score = np.round(rng.uniform(0, 3, n), int(rng.integers(1, 4)))
        err = np.round(rng.uniform(0, 20, n), int(rng.integers(0, 2)))
        tol = [0.05, 0.3, 1e-6][trial % 3]
        best = np.full(int(n_obj.max()) + 1, -np.inf)
        np.maximum.at(best, n_obj, score)
        band = np.floor((best[n_obj] - score) / tol + 1e-9)
        expected = np.lexsort((-score, err, band, -n_obj))
        assert np.array_equal(sort_order(n_obj, score, err, tol), expected)


def test_lexsort2_is_numpys_two_key_lexsort() -> None:
    """Continuous keys with a few ties (the fix-up of tied runs), many ties (the lexsort
    itself), NaN and -0.0 against 0.0."""
    from planner.stages.ranking import lexsort2

    rng = np.random.default_rng(8)
    for trial in range(300):
        n = int(rng.integers(0, 500))
        primary = rng.uniform(0, 20, n)
        if n and trial % 3 == 0:  # a few twins
            twins = rng.integers(0, n, max(1, n // 40))
            primary[twins] = primary[rng.integers(0, n, twins.size)]
        if trial % 3 == 1:  # ties everywhere
            primary = np.round(primary, 0)
        if n and trial % 7 == 0:
            primary[rng.integers(0, n)] = np.nan
        if trial % 5 == 0:
            primary[primary < 2] = 0.0
            primary[: n // 3][primary[: n // 3] == 0.0] = -0.0
        secondary = np.round(rng.uniform(-3, 0, n), int(rng.integers(0, 3)))
        assert np.array_equal(lexsort2(secondary, primary), np.lexsort((secondary, primary)))


def _random_poses(rng: np.random.Generator, c: int) -> tuple[np.ndarray, np.ndarray]:
    """(c, 3, 3) random rotations and (c, 3) positions about 1 m in front of ``K``'s camera."""
    q = rng.normal(size=(c, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    rot = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
    pos = np.column_stack([rng.uniform(-0.4, 0.4, (c, 2)), rng.uniform(0.8, 1.2, c)])
    return rot, pos


@pytest.mark.parametrize("n_cups", [2, 16])
@pytest.mark.parametrize("threads", ["1", "3"])
def test_posed_scores_are_those_of_the_centres(
    monkeypatch: pytest.MonkeyPatch, n_cups: int, threads: str
) -> None:
    """evaluate_posed (centres made row by row, slices in threads) gives evaluate's answers,
    bit for bit, with objects under one, two and three or more cups and cups off the image."""
    from planner.compute import threads as thr
    from planner.stages import ranking
    from planner.stages.normal_check import cup_centers
    from planner.stages.ranking import evaluate_posed

    monkeypatch.setenv(thr.THREADS_ENV, threads)
    monkeypatch.setattr(ranking, "PARALLEL_MIN_ROWS", 64)
    rng = np.random.default_rng(n_cups)
    g = int(np.ceil(np.sqrt(n_cups)))
    cups = np.array([[0.02 * (i % g), 0.02 * (i // g), 0.0] for i in range(n_cups)])
    rot, pos = _random_poses(rng, 500)
    active = rng.random((500, n_cups)) < 0.8
    c = two_objects()
    n_ref, s_ref = evaluate(cup_centers(rot, pos, cups), active, c, K)
    n_obj, s = evaluate_posed(rot, pos, cups, active, c, K)
    assert np.array_equal(n_obj, n_ref) and np.array_equal(s, s_ref)
    assert {1, 2} <= set(n_ref.tolist())  # rows on one object and on two
    assert (n_ref == 0).any() or n_cups == 16  # and two-cup rows wholly off the image
    if n_cups == 16:
        assert (s_ref[:, 2] > 0).any()  # alignments of objects under three or more cups
