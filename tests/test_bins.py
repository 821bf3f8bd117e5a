"""Synthetic bins (MuJoCo + Open3D), the evaluation and the picking experiment, on small bins."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import Gripper, PlannerConfig, plan
from planner.geometry.camera import point_map
from planner.result import Grasp
from planner.scene import Scene
from planner.sim.bin_items import Tote, sample_items
from planner.sim.bins import generate_bin, render_bin
from planner.sim.evaluation import evaluate_grasp, evaluate_scenes, summarize, write_tables
from planner.sim.experiment import lifted_objects, report, run_trial
from planner.sim.raycast import cast
from planner.sim.seal_judge import SealJudge, all_sealed
from planner.sim.truth_meshes import camera_frame_meshes


@pytest.fixture(scope="module")
def boxes():  # type: ignore[no-untyped-def]
    return generate_bin("boxes", 3, n_objects=5)


def test_bins_are_reproducible_and_settled(boxes) -> None:  # type: ignore[no-untyped-def]
    scene, sim = boxes
    again, _ = generate_bin("boxes", 3, n_objects=5)
    assert np.array_equal(scene.depth, again.depth)
    assert not np.array_equal(scene.depth, generate_bin("boxes", 4, n_objects=5)[0].depth)
    poses = sim.poses()
    tote = Tote()
    assert np.all(np.abs(poses[:, 0, 3]) < tote.size[0] / 2)
    assert np.all(np.abs(poses[:, 1, 3]) < tote.size[1] / 2)
    assert np.all((poses[:, 2, 3] > 0) & (poses[:, 2, 3] < tote.height + 0.1))
    assert np.abs(sim.data.qvel).max() < 0.05  # at rest


def test_ground_truth_and_noise(boxes) -> None:  # type: ignore[no-untyped-def]
    scene, _ = boxes
    t = scene.truth
    ids = t["object_id"]
    assert set(np.unique(ids)) >= {0, 1, 2, 3, 4, 5}
    assert t["normals"].shape == (*scene.shape, 3) and len(t["masses"]) == 5
    a = scene.affordance
    assert a.min() >= 0 and a.max() <= 1 and a[ids == 0].max() == 0
    assert np.mean(a[ids > 0] > 0.5) > 0.3  # carton faces seal
    valid = (scene.depth > 0) & (t["depth"] > 0)
    err = np.abs(scene.depth[valid] - t["depth"][valid])
    assert 0.0003 < np.median(err) < 0.003  # millimetre noise
    gy, gx = np.gradient(t["depth"])
    edge = np.hypot(gx, gy) > 0.006
    assert np.mean(scene.depth[edge] == 0) > 0.3  # readings drop out at depth edges
    assert np.mean(scene.depth[~edge] == 0) < 0.05


def test_saved_bin_rebuilds_its_true_surface(boxes, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The .npz alone (meshes, poses, tote, camera pose) ray-casts back to the true depth."""
    scene, sim = boxes
    scene.save(tmp_path / "bin.npz")
    t = Scene.load(tmp_path / "bin.npz").truth
    assert t["mesh_vertex_offsets"].shape == (6,) and t["object_size"].shape == (5, 3)
    assert list(t["kinds"]) == [it.kind for it in sim.items]
    assert np.allclose(t["tote_size"], [0.40, 0.30, 0.15])
    h, w = scene.shape
    depth, labels, _ = cast(camera_frame_meshes(t), scene.K, w, h)
    assert np.array_equal(labels, t["object_id"])
    assert np.abs(depth - t["depth"]).max() < 1e-6
    # A box's stored half extents are its mesh's.
    v = t["mesh_vertices"][t["mesh_vertex_offsets"][0] : t["mesh_vertex_offsets"][1]]
    assert np.allclose(v.max(axis=0), t["object_size"][0])


def test_judge_catches_a_cup_cylinder_in_the_tote_wall(boxes) -> None:  # type: ignore[no-untyped-def]
    """Object surface within 8 mm of a wall's inner face, below its top: a 10 mm cup straight
    down from the camera there puts its cylinder into the wall."""
    scene, _ = boxes
    t = scene.truth
    P = point_map(t["depth"], scene.K)
    W = P @ scene.T_world_camera[:3, :3].T + scene.T_world_camera[:3, 3]
    sx, sy, h = t["tote_size"]
    near = (t["object_id"] > 0) & (W[..., 2] < h - 0.01)
    near &= (np.abs(W[..., 0]) > sx / 2 - 0.008) | (np.abs(W[..., 1]) > sy / 2 - 0.008)
    rows, cols = np.nonzero(near)
    assert len(rows) > 10
    judge = SealJudge.from_scene(scene)
    seals = judge.cups(P[rows, cols], np.tile([0.0, 0.0, 1.0], (len(rows), 1)), 0.01)
    assert all(s.reason == "cylinder hits the tote wall" and s.score == 0 for s in seals)


def test_fruit_is_poured_in_touching_layers() -> None:
    _, sim = generate_bin("fruits", 5, n_objects=24, width=160, height=120)
    z = sim.poses()[sim.present][:, :3, 3]
    assert sim.present.sum() >= 22
    assert (z[:, 2] > 0.09).sum() >= 3  # a second layer, above 6-10 cm fruit on the floor
    d = np.linalg.norm(z[:, None] - z[None], axis=-1) + np.eye(len(z))
    assert np.median(d.min(axis=1)) < 0.095  # neighbours touch (centres a diameter apart)


def test_object_sets() -> None:
    rng = np.random.default_rng(0)
    fruits = sample_items("fruits", 30, rng)
    assert {i.kind for i in fruits} <= {"sphere", "ellipsoid"}
    assert all(0.06 <= 2 * max(i.size) <= 0.10 + 1e-9 for i in fruits)
    daily = sample_items("daily", 60, rng)
    assert {i.kind for i in daily} == {"box", "cylinder", "bottle", "flat", "irregular"}
    with pytest.raises(Exception, match="object set"):
        sample_items("tools", 3, rng)


def test_removing_objects_resettles() -> None:
    _, sim = generate_bin("boxes", 3, n_objects=5)
    sim.remove([0, 1])
    after = render_bin(sim.items, sim.poses(), sim.present, sim.tote, np.random.default_rng(0))
    ids = set(np.unique(after.truth["object_id"]).tolist())
    assert 1 not in ids and 2 not in ids and {3, 4, 5} & ids


def test_evaluation_against_truth(boxes, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scene, _ = boxes
    g = Gripper.load("two_cup")
    r = plan(scene, g)
    assert r.best is not None
    cups, n_true = evaluate_grasp(scene, r.best, g)
    assert len(cups) == int(r.best.active.sum())
    for c in cups:
        assert c.position_error_mm < 10 and c.orientation_error_deg < 20
        assert c.reason != "map"  # judged on the true meshes
    rows, cup_rows = evaluate_scenes([scene], g, PlannerConfig())
    s = summarize("boxes two_cup truth", rows, cup_rows)
    assert s["scenes"] == 1 and 0 <= s["seal_rate"] <= 1 and s["seal_by"] == "judge"
    assert s["grasp_seal_rate"] == float(rows[0].all_sealed)
    assert rows[0].n_obj_true == n_true
    paths = write_tables([s], {"boxes two_cup truth": cup_rows}, tmp_path)
    assert all(p.exists() for p in paths)
    assert "boxes two_cup truth" in (tmp_path / "summary.md").read_text()


def test_lift_model(boxes) -> None:  # type: ignore[no-untyped-def]
    scene, _ = boxes
    gripper = Gripper.load("two_cup")
    r = plan(scene, gripper)
    g = next(g for g in r.grasps if all_sealed(SealJudge.from_scene(scene).grasp(g, gripper)))
    lifted = lifted_objects(scene, g, gripper, capacity_kg=10.0)
    assert lifted
    assert lifted_objects(scene, g, gripper, capacity_kg=1e-4) == []
    lifted_up = Grasp(**{**g.__dict__, "cup_centers": g.cup_centers + [0, 0, -0.05]})  # type: ignore[arg-type]
    assert lifted_objects(scene, lifted_up, gripper, 10.0) == []  # 5 cm short of the surface


def test_experiment_trials_and_report(tmp_path: Path) -> None:
    g = Gripper.load("two_cup")
    multi = run_trial("boxes", "multi", 11, g, PlannerConfig(), n_objects=5)
    single = run_trial("boxes", "single", 11, g, PlannerConfig(), n_objects=5)
    assert single.multi_attempts == 0
    for t in (multi, single):  # a lift needs every cup sealed; a cylinder hit is no seal
        assert t.cylinder_hits <= t.seal_failures <= t.attempts - t.successes
    assert 0 < multi.picked <= 5 and multi.attempts <= 10
    assert single.picked <= single.attempts  # one cup lifts one object at most
    assert multi.pph > 0 and single.pph > 0
    paths = report([multi, single], tmp_path)
    text = (tmp_path / "summary.md").read_text()
    assert "ratio multi/single" in text and "467 -> 677" in text
    assert all(p.exists() for p in paths)


def test_cli_generate_and_eval(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from console.cli import main

    out = tmp_path / "bins"
    assert (
        main(
            [
                "scenes",
                "generate",
                "--set",
                "daily",
                "--count",
                "2",
                "--objects",
                "4",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert len(list(out.glob("*.npz"))) == 2
    assert (
        main(
            [
                "eval",
                "--scenes",
                str(out),
                "--affordance",
                "analytic",
                "--out",
                str(tmp_path / "ev"),
            ]
        )
        == 0
    )
    assert "daily two_cup analytic" in capsys.readouterr().out
    assert main(["eval", "--scenes", str(tmp_path / "empty")]) == 2


def test_eval_runs_on_the_real_scene(
    real_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from console.cli import main

    assert main(["eval", "--scenes", str(real_dir), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "suction_fcn_demo two_cup map" in out and "| nan |" in out  # n_obj: no truth
    rows = (tmp_path / "cups.csv").read_text().splitlines()
    assert len(rows) >= 3  # a header and the active cups, with affordance and normal agreement
