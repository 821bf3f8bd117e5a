"""The contact stage: lip coverage, tilt refinement, stroke, clearance cylinder, n_obj under
the discs; constructed scenes where the answer is known, and the real scene.

A little over 400 lines: the constructed scenes share the helpers at the top (plane depths,
tilted two-cup poses), and splitting them across files would copy those helpers; the order
tests already live in test_contact_order.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Gripper, PlannerConfig, Scene, plan
from planner.contact.check import check_contacts
from planner.contact.stage import params_from
from planner.contact.surface import REASONS, ContactParams, ContactView, fit_discs, observe
from planner.geometry.camera import point_map
from planner.sim.primitives import Box, intrinsics, render
from planner.single_cup.goals import check_goals
from planner.stages.clustering import cluster_points
from planner.stages.points import affordable_points
from planner.stages.ranking import evaluate

FLOOR = 0.8
K = intrinsics(640, 480)


def ry(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def view_of(scene: Scene, config: PlannerConfig | None = None) -> ContactView:
    """The scene with the clustering stage's labels, as the pipeline hands it over."""
    cfg = config or PlannerConfig()
    labels = cluster_points(affordable_points(scene, cfg), scene.depth, cfg).labels
    return ContactView(scene.depth, scene.K, labels)


def plane_depth(normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(480, 640) depth of the plane through ``point`` with ``normal`` seen by K."""
    v, u = np.mgrid[0:480, 0:640].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return (normal @ point / (rays @ normal)).astype(np.float32)


def two_cup_at(
    centre: tuple[float, float, float], gripper: Gripper
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One candidate, approach +z (straight down the optical axis), TCP at ``centre``."""
    rot = np.eye(3)[None]
    pos = np.array([centre], float)
    act = np.ones((1, gripper.n_cups), bool)
    return rot, pos, act


def test_fit_recovers_a_tilted_plane_and_full_coverage(two_cup: Gripper) -> None:
    n = np.array([math.sin(math.radians(17)), 0.0, -math.cos(math.radians(17))])
    depth = plane_depth(n, np.array([0.0, 0.0, 0.6]))
    view = ContactView(depth, K, np.ones(depth.shape, np.int32))
    params = ContactParams(cup_radius=two_cup.cup_radius)
    fit = fit_discs(np.array([[0.0, 0.0, 0.6]]), np.eye(3)[None], view, params)
    assert np.degrees(np.arccos(fit.normal[0] @ n)) < 0.5
    assert fit.coverage[0] == 1.0 and fit.label[0] == 1 and fit.foreign[0] == 0
    assert fit.roughness[0] < 0.0005


def test_cup_over_a_box_edge_loses_the_candidate_or_the_cup(
    scenes: dict[str, Scene], two_cup: Gripper, four_cup: Gripper
) -> None:
    # large_box: 80 x 200 mm, top at z = 0.70, x in [-40, 40] mm.
    scene = scenes["large_box"]
    view = view_of(scene)
    top = FLOOR - 0.10
    params = params_from(PlannerConfig(), two_cup, 2)
    # Cups at x = -13 and +37 mm: cup 1's disc reaches 7 mm past the edge.
    res = check_contacts(
        *two_cup_at((0.012, 0.0, top), two_cup), two_cup.cup_positions, view, params
    )
    assert res.count == 0 and res.removed == {"lip over an edge": 1}
    # The same, both cups well inside: it passes and both cups seal.
    cand = two_cup_at((0.0, 0.0, top), two_cup)
    res = check_contacts(*cand, two_cup.cup_positions, view, params)
    assert res.count == 1 and res.active.all() and np.all(res.seal > 0.5)
    # Four cups with one column over the edge: those two are switched off, the rest stay.
    p4 = params_from(PlannerConfig(), four_cup, 2)
    res = check_contacts(
        *two_cup_at((0.012, 0.06, top), four_cup), four_cup.cup_positions, view, p4
    )
    assert res.count == 1
    over = four_cup.cup_positions[:, 0] > 0
    assert not res.active[0, over].any() and res.active[0, ~over].all()
    assert all(REASONS[c] == "lip over an edge" for c in res.reason[0, over])
    assert res.switched_off == {"lip over an edge": 2}


def test_tilted_box_approach_refined_off_the_lattice(two_cup: Gripper) -> None:
    # 23 degrees lies between lattice directions (20, 30): the lattice alone is 3 deg off.
    scene = render(
        [Box((0.0, 0.0, FLOOR - 0.08), (0.12, 0.12, 0.06), rotation=ry(23.0))],
        name="tilted_23",
    )
    true_n = ry(23.0) @ np.array([0.0, 0.0, -1.0])
    lattice = plan(scene, two_cup, PlannerConfig(contact=False)).best
    refined = plan(scene, two_cup).best
    assert lattice is not None and refined is not None and refined.kind == "multi"

    def err(g: np.ndarray) -> float:
        return float(np.degrees(np.arccos(np.clip(g @ -true_n, -1, 1))))

    assert err(lattice.approach) > 2.5
    assert err(refined.approach) < 1.0
    # The TCP plane lies on the surface: every active cup centre is on the top face's plane.
    top = np.array([0.0, 0.0, FLOOR - 0.08]) + ry(23.0) @ np.array([0.0, 0.0, -0.03])
    off = (refined.cup_centers[refined.active] - top) @ true_n
    assert np.all(np.abs(off) < 0.001)


def boxes_of_heights(h0: float, h1: float) -> Scene:
    """Two 40 x 60 mm boxes, centres 50 mm apart along x (the two-cup pitch), heights h0, h1."""
    return render(
        [
            Box((-0.025, 0.0, FLOOR - h0 / 2), (0.04, 0.06, h0)),
            Box((0.025, 0.0, FLOOR - h1 / 2), (0.04, 0.06, h1)),
        ],
        name="steps",
    )


def test_heights_beyond_the_stroke_are_refused_within_accepted(two_cup: Gripper) -> None:
    stroke = params_from(PlannerConfig(), two_cup, 2).stroke
    far = boxes_of_heights(0.06, 0.06 + stroke + 0.004)
    r = plan(far, two_cup)
    assert r.kind != "multi" or r.best.n_objects < 2
    assert r.stage("contact").detail["removed"].get("stroke", 0) > 0
    near = boxes_of_heights(0.06, 0.06 + stroke - 0.003)
    r = plan(near, two_cup)
    b = r.best
    assert b is not None and b.kind == "multi" and b.n_objects == 2 and b.active.all()
    # The TCP plane is at the highest contact (the taller box's top, z = 0.8 - h1) ...
    high = FLOOR - (0.06 + stroke - 0.003)
    assert abs(b.position[2] - high) < 0.0015
    # ... and the other cup needs the height difference of bellows stroke.
    lip = r.artifacts.contact.lip_height[0]
    assert sorted(lip.tolist()) == pytest.approx([0.0, stroke - 0.003], abs=0.0015)


WALL_FACE = 0.041


def wall_scene() -> Scene:
    """A flat 20 mm pack on the floor (x in [-40, 40] mm) beside a 120 mm tall, 10 mm thick
    wall whose face is at x = 41 mm."""
    return render(
        [
            Box((0.0, 0.0, FLOOR - 0.01), (0.08, 0.10, 0.02)),
            Box((WALL_FACE + 0.005, 0.0, FLOOR - 0.06), (0.01, 0.14, 0.12)),
        ],
        name="wall",
    )


def test_cup_next_to_a_wall_fails_the_cylinder(two_cup: Gripper) -> None:
    scene = wall_scene()
    view = view_of(scene)
    params = params_from(PlannerConfig(), two_cup, 1)
    top = FLOOR - 0.02
    # Cup axes 12 mm from the wall face (inside r + margin = 13 mm) and 31 mm; both discs lie
    # on the pack (the first ends 1 mm short of its edge).
    goals = np.array([[0.029, 0.0, top], [0.010, 0.0, top]])
    res = check_goals(goals, np.tile([0.0, 0.0, -1.0], (2, 1)), view, params)
    assert res.source.tolist() == [1]
    assert res.removed == {"cylinder hits the scene": 1}
    # Without the cylinder check (zero height) the first goal passes too.
    flat = ContactParams(**{**params.__dict__, "cylinder_height": 0.0})
    res = check_goals(goals, np.tile([0.0, 0.0, -1.0], (2, 1)), view, flat)
    assert res.source.tolist() == [0, 1]


def test_single_cup_fallback_moves_off_the_wall(two_cup: Gripper) -> None:
    scene = wall_scene()
    pm = point_map(scene.depth, scene.K)
    on_pack = scene.truth["object_id"] == 1
    inner = on_pack & (np.abs(pm[..., 0]) < 0.025) & (np.abs(pm[..., 1]) < 0.035)
    aff = np.where(inner, 0.8, 0.0).astype(np.float32)
    # The best affordance right beside the wall, where the cup's cylinder would hit it.
    near = on_pack & (np.abs(pm[..., 0] - 0.029) < 0.0015) & (np.abs(pm[..., 1]) < 0.002)
    aff[near] = 1.0
    scene = Scene.from_arrays(scene.depth, scene.K, aff, name="wall", truth=scene.truth)
    cfg = PlannerConfig(mode="single")
    unchecked = plan(scene, two_cup, cfg.with_(contact=False)).best
    checked_r = plan(scene, two_cup, cfg)
    checked = checked_r.best
    assert unchecked is not None and checked is not None
    cup_u = unchecked.cup_centers[unchecked.active][0]
    cup_c = checked.cup_centers[checked.active][0]
    assert WALL_FACE - cup_u[0] < two_cup.cup_radius + 0.003
    assert WALL_FACE - cup_c[0] > two_cup.cup_radius + 0.003
    st = checked_r.stage("fallback contact")
    assert st.detail["removed"].get("cylinder hits the scene", 0) >= 1
    assert not st.detail["first_goal_passed"]


def test_n_obj_counts_the_clusters_under_the_discs(two_cup: Gripper) -> None:
    depth = plane_depth(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 0.6]))
    labels = np.zeros(depth.shape, np.int32)
    cols = point_map(depth, K)[..., 0]
    labels[cols < -0.001] = 1
    labels[cols > 0.001] = 2
    view = ContactView(depth, K, labels)
    params = params_from(PlannerConfig(), two_cup, 2)
    # Cups at x = -25 mm (label 1) and x = +25 mm (label 2): two objects.
    rot, pos, act = two_cup_at((0.0, 0.0, 0.6), two_cup)
    res = check_contacts(rot, pos, act, two_cup.cup_positions, view, params)
    assert res.count == 1 and sorted(res.label[0].tolist()) == [1, 2]
    # Cups at x = -5 and +45 mm: the first one's disc straddles both clusters on one plane.
    res = check_contacts(rot, pos + [0.02, 0, 0], act, two_cup.cup_positions, view, params)
    assert res.count == 0 and res.removed == {"disc spans two objects": 1}


def test_n_obj_from_discs_not_centres(two_cup: Gripper) -> None:
    """A cup whose centre pixel is unlabelled (a hole in the mask) still holds its object."""
    from planner.stages.clustering import Clusters

    depth = plane_depth(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 0.6]))
    pm = point_map(depth, K)
    labels = np.where(pm[..., 0] < 0, 1, 2).astype(np.int32)
    # A 3 x 3 pixel hole in the mask right under cup 1's centre (x = +25 mm).
    u = round(K[0, 0] * 0.025 / 0.6 + K[0, 2])
    v = round(K[1, 2])
    labels[v - 1 : v + 2, u - 1 : u + 2] = 0
    view = ContactView(depth, K, labels)
    rot, pos, act = two_cup_at((0.0, 0.0, 0.6), two_cup)
    res = check_contacts(
        rot, pos, act, two_cup.cup_positions, view, params_from(PlannerConfig(), two_cup, 2)
    )
    assert res.count == 1 and sorted(res.label[0].tolist()) == [1, 2]
    clusters = Clusters(
        labels,
        np.zeros(depth.shape, np.float32),
        np.tile([1.0, 0, 0], (3, 1)),
        np.zeros((3, 3)),
        np.array([0, 1, 1]),
    )
    at_centres, _ = evaluate(res.centers, res.active, clusters, K)
    under_discs, _ = evaluate(res.centers, res.active, clusters, K, res.label)
    assert at_centres.tolist() == [1] and under_discs.tolist() == [2]


def test_real_scene_keeps_multi_cup_grasps(
    real_scene: Scene, two_cup: Gripper, four_cup: Gripper
) -> None:
    for g in (two_cup, four_cup):
        r = plan(real_scene, g)
        b = r.best
        assert b is not None and b.kind == "multi" and b.active.sum() >= 2
        st = r.stage("contact")
        assert 0 < st.count_out <= st.count_in
        seal = r.artifacts.contact.seal[0]
        assert np.all(seal[b.active] >= 0.5) and np.all(seal[~b.active] == 0)
        assert np.all(r.artifacts.contact.tilt_deg[0][b.active] <= 10.0 + 1e-9)


def test_the_contact_stage_answers_the_same_on_the_rows_it_can_reach(
    monkeypatch: pytest.MonkeyPatch, real_scene: Scene, two_cup: Gripper
) -> None:
    """The ranking stage hands the contact stage only its head and contact_max_candidates
    rows beyond (planner/contact/order.py rows_reached): the same survivors and counts as the
    whole ranked list, with a head of 200 rows so that the cut falls inside the real list."""
    import dataclasses

    import planner.contact.order as order_mod
    import planner.contact.stage as contact_mod

    monkeypatch.setattr(contact_mod, "INTERLEAVE_ROWS", 200)
    monkeypatch.setattr(order_mod, "INTERLEAVE_ROWS", 200)
    cfg = PlannerConfig(contact_max_candidates=64)
    full = plan(real_scene, two_cup, PlannerConfig(contact=False))
    ranked = full.ranked
    reach = order_mod.rows_reached(cfg.contact_max_candidates)
    assert ranked is not None and ranked.count > reach == 264
    clusters = full.artifacts.clusters
    assert clusters is not None
    cut = dataclasses.replace(
        ranked,
        **{
            f: getattr(ranked, f)[:reach]
            for f in (
                "positions",
                "rotations",
                "cup_centers",
                "active",
                "n_objects",
                "scores",
                "approach_error_deg",
                "angles_deg",
            )
        },
    )
    a = contact_mod.contact_multi(ranked, clusters, real_scene.depth, real_scene.K, two_cup, cfg)
    b = contact_mod.contact_multi(
        cut, clusters, real_scene.depth, real_scene.K, two_cup, cfg, ranked.count
    )
    assert a.ranked.count > 0 and a.detail == b.detail and a.reason == b.reason
    for f in ("positions", "rotations", "cup_centers", "active", "scores"):
        assert np.array_equal(getattr(a.ranked, f), getattr(b.ranked, f)), f
    assert np.array_equal(a.contact.source, b.contact.source)
    # The whole plan hands over the cut list and reports the whole count.
    r = plan(real_scene, two_cup, cfg)
    assert r.stage("ranking").count_out == r.stage("contact").count_in == ranked.count


def test_contact_off_is_the_paper_pipeline(scenes: dict[str, Scene], two_cup: Gripper) -> None:
    r = plan(scenes["two_boxes"], two_cup, PlannerConfig(contact=False))
    assert "contact" not in [s.name for s in r.trace] and r.artifacts.contact is None


def test_one_surface_split_into_two_clusters_is_one_object(two_cup: Gripper) -> None:
    """Two cups on one plane with different labels: one object when the surface between them
    is continuous (an affordance dip) or a higher object lies across it; two when a gap shows
    the lower surface behind, or no readings over more than a few millimetres."""
    from planner.contact.seams import merge_split_surfaces

    base = plane_depth(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 0.6]))
    x = point_map(base, K)[..., 0]
    labels = np.where(x < -0.009, 1, np.where(x > 0.009, 2, 0)).astype(np.int32)
    params = params_from(PlannerConfig(), two_cup, 2)
    counts = {}
    for name, dz in (("occluder", -0.03), ("gap", 0.03), ("seam", 0.0), ("void", -0.6)):
        depth = np.where(np.abs(x) < 0.008, base + dz, base).astype(np.float32)
        depth[depth < 0.1] = 0.0
        view = ContactView(depth, K, labels)
        res = check_contacts(
            *two_cup_at((0.0, 0.0, 0.6), two_cup), two_cup.cup_positions, view, params
        )
        assert res.count == 1 and sorted(res.label[0].tolist()) == [1, 2]
        counts[name] = len(set(merge_split_surfaces(res, view, params)[0].tolist()))
    assert counts == {"occluder": 1, "gap": 2, "seam": 1, "void": 2}


def test_curvature_counts_in_the_seal_estimate(two_cup: Gripper) -> None:
    """A can lying on its side: square to it, the lip still has to follow r^2 / 2R. The seal
    judge's calibration gives a 60 mm can 0.73 along its normal for r = 10 mm."""
    params = params_from(PlannerConfig(), two_cup, 1)
    _, u = np.mgrid[0:480, 0:640].astype(float)
    xx = (u - K[0, 2]) / K[0, 0] * 0.6  # x at depth 0.6 along each column
    results = {}
    for radius in (0.012, 0.03, 0.1):
        # The top of a horizontal cylinder along y, at depth 0.6.
        z = 0.6 + radius - np.sqrt(np.maximum(radius**2 - xx**2, 0.0))
        depth = np.where(np.abs(xx) < 0.9 * radius, z, 0.7).astype(np.float32)
        view = ContactView(depth, K, np.ones(depth.shape, np.int32))
        res = check_goals(np.array([[0.0, 0.0, 0.6]]), np.array([[0.0, 0.0, -1.0]]), view, params)
        results[radius] = res
    # On a 12 mm can the rim stands 5.4 mm off the fitted plane: too far to deform, and too far
    # for the lip sample at r to count as on the surface.
    assert results[0.012].count == 0
    assert set(results[0.012].removed) <= {"lip deforms too far", "lip over an edge"}
    assert results[0.03].count == 1 and results[0.03].seal[0, 0] == pytest.approx(0.73, abs=0.05)
    assert results[0.1].count == 1 and results[0.1].seal[0, 0] > 0.9


def test_observe_is_the_back_projection_of_the_pixel_each_point_projects_to() -> None:
    """The compiled look-up against the pinhole model, point by point: off the image, behind
    the camera and on pixels without a reading it gives NaN and label 0."""
    from planner.geometry.camera import backproject

    rng = np.random.default_rng(2)
    depth = rng.uniform(0.5, 1.0, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    labels = rng.integers(0, 4, depth.shape).astype(np.int32)
    k = intrinsics(64, 48)
    q = np.stack(
        [rng.uniform(-0.5, 0.5, 500), rng.uniform(-0.4, 0.4, 500), rng.uniform(-0.2, 1.0, 500)],
        axis=-1,
    ).reshape(50, 10, 3)
    p, lab = observe(q, ContactView(depth, k, labels))
    assert p.shape == q.shape and lab.shape == q.shape[:2]
    for qi, pi, li in zip(q.reshape(-1, 3), p.reshape(-1, 3), lab.reshape(-1), strict=True):
        col = row = -1
        if qi[2] > 1e-6:
            col = int(np.floor((k[0, 0] * qi[0] + k[0, 1] * qi[1]) / qi[2] + k[0, 2] + 0.5))
            row = int(np.floor(k[1, 1] * qi[1] / qi[2] + k[1, 2] + 0.5))
        if 0 <= col < 64 and 0 <= row < 48 and depth[row, col] > 0:
            want = backproject(np.float64(row), np.float64(col), np.float64(depth[row, col]), k)
            np.testing.assert_allclose(pi, want, atol=1e-12)
            assert li == labels[row, col]
        else:
            assert np.all(np.isnan(pi)) and li == 0


def test_a_crease_joins_one_object_and_a_step_splits_two(two_cup: Gripper) -> None:
    """Two cups with different cluster labels: on two faces of one roof-shaped object, 8 deg
    each way (continuous, off square, so not one plane), they hold one object; across a 6 mm
    step between two flat tops, two."""
    from planner.contact.seams import merge_split_surfaces

    t = math.radians(8.0)
    left = plane_depth(np.array([-math.sin(t), 0.0, -math.cos(t)]), np.array([0.0, 0.0, 0.6]))
    right = plane_depth(np.array([math.sin(t), 0.0, -math.cos(t)]), np.array([0.0, 0.0, 0.6]))
    flat = plane_depth(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 0.6]))
    x = point_map(flat, K)[..., 0]
    labels = np.where(x < 0.0, 1, 2).astype(np.int32)
    params = params_from(PlannerConfig(), two_cup, 2)
    counts = {}
    for name, depth in (
        ("crease", np.maximum(left, right)),
        ("step", np.where(x < 0.0, flat, flat + 0.006).astype(np.float32)),
    ):
        view = ContactView(depth, K, labels)
        res = check_contacts(
            *two_cup_at((0.0, 0.0, 0.6), two_cup), two_cup.cup_positions, view, params
        )
        assert res.count == 1 and sorted(res.label[0].tolist()) == [1, 2], name
        counts[name] = len(set(merge_split_surfaces(res, view, params)[0].tolist()))
    assert counts == {"crease": 1, "step": 2}
