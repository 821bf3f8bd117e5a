"""plan() end to end: constructed scenes give what a person expects; the real scene works."""

import json

import numpy as np
import pytest

from planner import Gripper, MotionInputError, PlannerConfig, ResourceLimitError, Scene, plan
from planner.geometry.camera import project
from planner.sim.primitives import Box, render

STAGES = [
    "points",
    "voxel grid",
    "orientations",
    "kernels",
    "convolution",
    "normal check",
    "clustering",
    "ranking",
    "contact",
]


def objects_under(scene: Scene, centers: np.ndarray) -> list[int]:
    uv = np.rint(project(centers, scene.K)).astype(int)
    return [int(scene.truth["object_id"][v, u]) for u, v in uv]


def test_two_boxes_one_cup_on_each(scenes: dict[str, Scene], two_cup: Gripper) -> None:
    r = plan(scenes["two_boxes"], two_cup)
    b = r.best
    assert b is not None and b.kind == "multi"
    assert b.n_objects == 2 and b.active.all()
    ids = objects_under(scenes["two_boxes"], b.cup_centers)
    assert sorted(ids) == [1, 2]
    assert [s.name for s in r.trace] == STAGES
    assert r.reason == ""


def test_large_box_both_cups_along_the_long_axis(
    scenes: dict[str, Scene], two_cup: Gripper
) -> None:
    b = plan(scenes["large_box"], two_cup).best
    assert b is not None and b.kind == "multi" and b.n_objects == 1 and b.active.all()
    assert objects_under(scenes["large_box"], b.cup_centers) == [1, 1]
    axis = b.cup_centers[0] - b.cup_centers[1]
    assert abs(axis[1]) / np.linalg.norm(axis) > np.cos(np.radians(10))  # the box is long in y
    assert b.scores[2] > 0.95  # J_o rewards cups along the object's major axis


def test_tilted_box_is_approached_along_its_normal(
    scenes: dict[str, Scene], two_cup: Gripper
) -> None:
    b = plan(scenes["tilted_box"], two_cup).best
    assert b is not None and b.kind == "multi"
    # The top face's normal (0, 0, -1) turned 20 degrees about y; check it against the truth.
    true_normal = np.array([-np.sin(np.radians(20)), 0.0, -np.cos(np.radians(20))])
    truth = scenes["tilted_box"].truth["normals"][scenes["tilted_box"].truth["object_id"] == 1]
    assert np.median(truth @ true_normal) > 0.999
    angle = np.degrees(np.arccos(np.clip(b.approach @ -true_normal, -1, 1)))
    assert angle < 3.0
    assert b.angles_deg[1] == pytest.approx(20.0, abs=0.01)


def test_sphere_falls_back_to_one_cup_on_top(scenes: dict[str, Scene], two_cup: Gripper) -> None:
    r = plan(scenes["sphere"], two_cup)
    b = r.best
    assert b is not None and b.kind == "single"
    assert b.active.sum() == 1
    cup = b.cup_centers[b.active][0]
    top = np.array([0.0, 0.0, 0.8 - 0.07])
    assert np.linalg.norm(cup - top) < 0.005
    assert np.degrees(np.arccos(b.approach[2])) < 5
    assert "normal check" in r.reason
    assert r.trace[-1].name == "fallback"
    assert all(g.kind == "single" for g in r.grasps)


def test_real_scene_multi_cup_grasp(real_scene: Scene, two_cup: Gripper) -> None:
    cfg = PlannerConfig()
    r = plan(real_scene, two_cup, cfg)
    b = r.best
    assert b is not None and b.kind == "multi" and b.active.sum() >= 2
    uv = np.rint(project(b.cup_centers[b.active], real_scene.K)).astype(int)
    assert np.all(real_scene.affordance[uv[:, 1], uv[:, 0]] > 0)
    pts = r.artifacts.points
    for c in b.cup_centers[b.active]:
        nearest = np.argmin(np.linalg.norm(pts.points - c, axis=1))
        assert np.linalg.norm(pts.points[nearest] - c) <= cfg.contact_tolerance
        assert -pts.normals[nearest] @ b.approach >= np.cos(np.radians(cfg.normal_tol_deg)) - 1e-9
    # The ranked list is sorted: more objects first, then J (within the tie tolerance).
    n_obj = r.ranked.n_objects
    assert np.all(np.diff(n_obj) <= 0)
    j = r.ranked.scores.sum(axis=1)
    for k in np.unique(n_obj):
        group = j[n_obj == k]
        assert group[0] >= group.max() - cfg.score_tie_tol
    assert len(r.grasps) == r.ranked.count
    assert r.grasps[0].score == pytest.approx(b.score)


def test_real_scene_all_grippers(real_scene: Scene, four_cup: Gripper, array_4x4: Gripper) -> None:
    r4 = plan(real_scene, four_cup)
    assert r4.best is not None and r4.best.kind == "multi"
    r16 = plan(real_scene, array_4x4, PlannerConfig(voxel_size=0.01))
    assert r16.best is not None
    assert r16.best.active.sum() >= (2 if r16.best.kind == "multi" else 1)


def test_options_change_what_they_should(real_scene: Scene, two_cup: Gripper) -> None:
    base = plan(real_scene, two_cup)
    nms = plan(real_scene, two_cup, PlannerConfig(nms=True))
    # Suppression acts in the ranking stage (the contact stage after it keeps a subset).
    ranked, ranked_nms = base.stage("ranking").count_out, nms.stage("ranking").count_out
    assert 0 < ranked_nms < ranked
    assert nms.stage("ranking").detail["nms_folded"] == ranked - ranked_nms
    assert np.allclose(nms.best.position, base.best.position)
    relax = plan(real_scene, two_cup, PlannerConfig(normal_check="relax"))
    assert relax.stage("normal check").count_out >= base.stage("normal check").count_out
    same = plan(real_scene, two_cup, PlannerConfig(tcp_domain="same"))
    assert same.stage("convolution").count_out <= base.stage("convolution").count_out
    o3d = plan(real_scene, two_cup, PlannerConfig(normals="open3d", clustering="dbscan"))
    assert o3d.best is not None and o3d.best.kind == "multi"


def test_nothing_affordable_returns_none_with_reason(real_scene: Scene, two_cup: Gripper) -> None:
    empty = real_scene.with_affordance(np.zeros(real_scene.shape, np.float32))
    r = plan(empty, two_cup)
    assert r.best is None and r.grasps == () and r.kind is None
    assert "no affordable point" in r.reason
    assert r.trace[0].count_out == 0


def test_too_fine_voxels_refused_with_size(real_scene: Scene, two_cup: Gripper) -> None:
    # At 0.2 mm every point is its own cell: 17 000 occupied cells x 1100 orientations need
    # about 900 MiB of work arrays, refused up front under a 256 MiB budget.
    fine = PlannerConfig(voxel_size=0.0002, min_points_per_voxel=0, max_memory_bytes=2**28)
    with pytest.raises(ResourceLimitError, match="MiB"):
        plan(real_scene, two_cup, fine)
    # With the default threshold no 0.2 mm cell is full, which is an answer, not an error.
    r = plan(real_scene, two_cup, PlannerConfig(voxel_size=0.0002))
    assert r.stage("voxel grid").count_out == 0 and "no voxel cell" in r.reason


def test_depth_spikes_cost_nothing(real_scene: Scene, two_cup: Gripper) -> None:
    """Far and near outliers on affordable pixels stretch the points' bounding box to 10^12
    cells (the old dense grid could not be allocated) but add no occupied cell; the grid's
    cells shift with the new minimum bound, so the plan is close to the spike-free one."""
    depth = real_scene.depth.copy()
    aff = real_scene.affordance.copy()
    for (r, c), z in zip(
        [(5, 5), (470, 630), (240, 10), (100, 600)], [99.0, 0.001, 60.0, 0.01], strict=True
    ):
        depth[r, c] = z
        aff[r, c] = 1.0
    spiky = Scene.from_arrays(depth, real_scene.K, aff)
    assert plan(spiky, two_cup).kind == "multi"
    # Without the contact stage's re-ranking, the grasp itself barely moves.
    no_contact = PlannerConfig(contact=False)
    r = plan(spiky, two_cup, no_contact)
    base = plan(real_scene, two_cup, no_contact)
    assert np.prod(np.array(r.stage("voxel grid").detail["shape"], dtype=float)) > 1e12
    n, n0 = r.stage("voxel grid").count_out, base.stage("voxel grid").count_out
    assert abs(n - n0) < 0.1 * n0
    assert r.best is not None and r.best.kind == "multi" and r.best.n_objects >= 1
    assert np.linalg.norm(r.best.position - base.best.position) < 0.05


def test_plans_carry_their_gripper(
    scenes: dict[str, Scene], two_cup: Gripper, four_cup: Gripper
) -> None:
    multi = plan(scenes["two_boxes"], four_cup)
    single = plan(scenes["sphere"], two_cup)
    assert multi.kind == "multi" and single.kind == "single"
    for r, g in ((multi, four_cup), (single, two_cup)):
        assert r.gripper is g
        assert all(x.gripper_digest == g.digest and x.gripper_name == g.name for x in r.grasps)
        assert r.best is not None and r.best.transformed(np.eye(4)).gripper_digest == g.digest
        d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
        assert d["gripper"]["digest"] == g.digest and d["gripper"]["cups"] == g.n_cups
        assert d["best"]["gripper"] == {"name": g.name, "digest": g.digest}
    assert two_cup.digest != four_cup.digest


def test_trajectory_cost_and_pose_are_checked(scenes: dict[str, Scene], two_cup: Gripper) -> None:
    def nan_cost(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        return np.full(positions.shape[0], np.nan)

    def unreachable(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        return np.full(positions.shape[0], np.inf)

    with pytest.raises(MotionInputError, match="NaN"):
        plan(scenes["sphere"], two_cup, trajectory_cost=nan_cost)
    with pytest.raises(MotionInputError, match="shape"):
        plan(scenes["sphere"], two_cup, trajectory_cost=lambda p, r: np.zeros(3))
    # +inf means "unreachable": allowed, and to_dict stays strict JSON (null).
    r = plan(scenes["sphere"], two_cup, trajectory_cost=unreachable)
    assert r.stage("fallback").detail["best_cost"] == np.inf
    out = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert out["trace"][-1]["detail"]["best_cost"] is None
    with pytest.raises(MotionInputError, match="tcp_pose"):
        plan(scenes["sphere"], two_cup, tcp_pose=(np.array([np.inf, 0, 0]), np.eye(3)))
    with pytest.raises(MotionInputError, match="orthonormal"):
        plan(scenes["two_boxes"], two_cup, tcp_pose=(np.zeros(3), 2 * np.eye(3)))


def test_custom_trajectory_cost_picks_the_cup(scenes: dict[str, Scene], two_cup: Gripper) -> None:
    def prefer_cup_1(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        # Near the identity yaw, a TCP on the +x side of the goal puts cup 1 (at -x) on it.
        return 10.0 * (3.0 - np.trace(rotations, axis1=1, axis2=2)) - positions[:, 0]

    r = plan(scenes["sphere"], two_cup, trajectory_cost=prefer_cup_1)
    assert r.best is not None and r.best.active_cups == [1]
    r0 = plan(scenes["sphere"], two_cup, tcp_pose=(np.array([-0.2, 0.0, 0.5]), np.eye(3)))
    assert r0.best is not None and r0.best.active_cups == [0]


def test_world_frame_transform(two_cup: Gripper) -> None:
    s = render([Box((0.0, 0.0, 0.75), (0.10, 0.06, 0.10))], name="one")
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera looking down at a z-up world
    T[:3, 3] = [0.5, 0.0, 1.0]
    s2 = Scene.from_arrays(s.depth, s.K, s.affordance, T_world_camera=T)
    r = plan(s2, two_cup)
    w = r.best_in_world()
    assert w is not None and w.frame == "world"
    assert np.allclose(w.position, T[:3, :3] @ r.best.position + T[:3, 3])
    assert w.approach[2] < -0.9  # approaching downwards in the world
