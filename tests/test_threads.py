"""The compiled loops split over threads (planner/compute/threads.py) give the answers of one
thread: the slices, the normal check's candidates, the engine's orientations, and whole plans."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from check_helpers import same_check

import planner.stages.engines as engines
import planner.stages.normal_check as normal_check
from planner import ConfigError, Gripper, PlannerConfig, Scene, plan
from planner.compute import threads
from planner.stages.kernels import kernel_offsets


def test_split_covers_the_range_in_order(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(threads.THREADS_ENV, "3")
    assert threads.split(10, 2) == [(0, 2), (2, 4), (4, 6), (6, 8), (8, 10)]
    assert threads.split(10, 4) == [(0, 5), (5, 10)]
    assert threads.split(100, 1) == [(100 * i // 12, 100 * (i + 1) // 12) for i in range(12)]
    assert threads.split(7, 4) == [(0, 7)]
    assert threads.split(0, 1) == [(0, 0)]
    monkeypatch.setenv(threads.THREADS_ENV, "1")
    assert threads.split(10**6, 1) == [(0, 10**6)]
    seen: list[str] = []

    def record(a: int, b: int) -> tuple[int, int]:
        seen.append(threading.current_thread().name)
        time.sleep(0.002)  # long enough for the pool's thread to take some slices
        return a, b

    monkeypatch.setenv(threads.THREADS_ENV, "2")
    assert threads.map_slices(record, 40, 1) == [(5 * i, 5 * i + 5) for i in range(8)]
    assert threading.current_thread().name in seen
    assert any(name.startswith("multicup") for name in seen)

    def fail(a: int, b: int) -> int:
        if a >= 20:
            raise ValueError("slice failed")
        return a

    with pytest.raises(ValueError, match="slice failed"):
        threads.map_slices(fail, 40, 1)
    for bad in ("0", "9", "two"):
        monkeypatch.setenv(threads.THREADS_ENV, bad)
        with pytest.raises(ConfigError, match="MULTICUP_THREADS"):
            threads.thread_count()
    monkeypatch.delenv(threads.THREADS_ENV)
    assert 1 <= threads.thread_count() <= min(len(os.sched_getaffinity(0)), 8)


def _hits_both_ways(monkeypatch: pytest.MonkeyPatch, *args: object) -> tuple[object, object]:
    monkeypatch.setenv(threads.THREADS_ENV, "1")
    one = engines.sparse_candidates(*args)  # type: ignore[arg-type]
    monkeypatch.setenv(threads.THREADS_ENV, "3")
    monkeypatch.setattr(engines, "PARALLEL_MIN_LOOKUPS", 1)
    several = engines.sparse_candidates(*args)  # type: ignore[arg-type]
    return one, several


def test_the_engine_in_threads_finds_the_hits_of_one(
    monkeypatch: pytest.MonkeyPatch, real_scene: Scene, four_cup: Gripper
) -> None:
    r = plan(real_scene, four_cup, PlannerConfig(contact=False))
    grid, o = r.artifacts.grid, r.artifacts.orientations
    off = kernel_offsets(o.rotations, four_cup.cup_positions, grid.voxel_size)
    h = int(r.stage("kernels").detail["half_size"])
    one, several = _hits_both_ways(monkeypatch, grid, off, h, 2)
    assert one.count > 1000  # type: ignore[attr-defined]
    for field in ("orientation", "cell", "mask"):
        assert np.array_equal(getattr(one, field), getattr(several, field)), field
    # Near the output budget a slice's share runs out first; one thread then decides.
    n = one.count  # type: ignore[attr-defined]
    budget = 2**30
    monkeypatch.setattr(engines, "CANDIDATE_BYTES", budget // (n + 5))  # room for n + 5
    one, several = _hits_both_ways(monkeypatch, grid, off, h, 2, False, budget)
    assert several.count == n and np.array_equal(one.cell, several.cell)  # type: ignore[attr-defined]
    monkeypatch.setattr(engines, "CANDIDATE_BYTES", budget // (n - 1) + 1)  # too few
    for t in ("1", "3"):
        monkeypatch.setenv(threads.THREADS_ENV, t)
        with pytest.raises(engines.ResourceLimitError, match="candidates"):
            engines.sparse_candidates(grid, off, h, 2, False, budget)


@pytest.mark.parametrize("relax", [False, True])
def test_the_normal_check_in_threads_answers_as_one(
    monkeypatch: pytest.MonkeyPatch, real_scene: Scene, two_cup: Gripper, relax: bool
) -> None:
    r = plan(real_scene, two_cup, PlannerConfig(contact=False))
    a = r.artifacts
    cands, o = a.candidates, a.orientations
    tcp = a.grid.centers(cands.cell)
    bins = normal_check.bin_points(a.points.points, 0.0087)
    assert bins is not None
    rule = normal_check.NormalRule(0.0087, 15.0, 2, relax)
    args = (cands, o.rotations, tcp, two_cup.cup_positions, bins, a.points.normals, rule)
    monkeypatch.setenv(threads.THREADS_ENV, "1")
    one = normal_check.check_normals_binned(*args)
    monkeypatch.setenv(threads.THREADS_ENV, "3")
    monkeypatch.setattr(normal_check, "PARALLEL_MIN_CANDIDATES", 7)
    several = normal_check.check_normals_binned(*args)
    same_check(several, one)
    assert one.candidates.count > 100 and not one.passed.all()


def test_whole_plans_are_the_same_in_one_thread_and_in_two(
    monkeypatch: pytest.MonkeyPatch, real_scene: Scene, array_4x4: Gripper
) -> None:
    monkeypatch.setattr(normal_check, "PARALLEL_MIN_CANDIDATES", 64)
    monkeypatch.setattr(engines, "PARALLEL_MIN_LOOKUPS", 1000)
    for g in (Gripper.load("two_cup"), array_4x4):
        monkeypatch.setenv(threads.THREADS_ENV, "1")
        one = plan(real_scene, g, PlannerConfig(nms=True))
        monkeypatch.setenv(threads.THREADS_ENV, "2")
        two = plan(real_scene, g, PlannerConfig(nms=True))
        assert one.to_dict()["grasps"] == two.to_dict()["grasps"]
        assert [s.count_out for s in one.trace] == [s.count_out for s in two.trace]
        assert one.stage("normal check").detail == two.stage("normal check").detail
        # Two threads make the clusters in the background: the same clusters, their time in
        # the detail (the stage's own time is the wait for them).
        c1, c2 = one.artifacts.clusters, two.artifacts.clusters
        assert c1 is not None and c2 is not None
        assert np.array_equal(c1.labels, c2.labels) and np.array_equal(c1.distance, c2.distance)
        assert np.array_equal(c1.axis, c2.axis) and np.array_equal(c1.size, c2.size)
        assert "background_ms" not in one.stage("clustering").detail
        assert two.stage("clustering").detail["background_ms"] > 0


def test_image_normals_and_direction_angles_in_threads_are_those_of_one(
    monkeypatch: pytest.MonkeyPatch, real_scene: Scene
) -> None:
    import planner.geometry.camera as camera
    import planner.stages.orientations as orientations
    import planner.stages.points as points

    monkeypatch.setattr(camera, "PARALLEL_MIN_PIXELS", 100)
    monkeypatch.setattr(orientations, "PARALLEL_MIN_VECTORS", 100)
    pts = points.affordable_points(real_scene, PlannerConfig())
    rows, cols = pts.pixels[:, 0], pts.pixels[:, 1]
    out = {}
    for t in ("1", "3"):
        monkeypatch.setenv(threads.THREADS_ENV, t)
        normals = camera.normals_at(real_scene.depth, real_scene.K, rows, cols, 2.0)
        out[t] = (normals, *orientations.direction_angles(normals))
    assert len(rows) > 1000 and np.any(out["1"][0] != 0)
    for a, b in zip(out["1"], out["3"], strict=True):
        assert np.array_equal(a, b)


def test_principal_axes_in_slices_are_those_of_one_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    """The ranking's eighs split across threads: the same values, strided as eigh returns
    them (einsum sums a contiguous copy in another order)."""
    import planner.stages.ranking as ranking

    rng = np.random.default_rng(5)
    points = rng.normal(size=(500, 16, 3)) * 0.01 + 0.4
    member = rng.random((500, 16)) < 0.6
    member[:, :3] = True
    monkeypatch.setenv(threads.THREADS_ENV, "1")
    one = ranking._principal_axis(member, points)
    monkeypatch.setenv(threads.THREADS_ENV, "3")
    monkeypatch.setattr(ranking, "PARALLEL_MIN_AXES", 7)
    several = ranking._principal_axis(member, points)
    assert np.array_equal(one, several) and one.strides == several.strides
    assert np.allclose(np.linalg.norm(several, axis=1), 1.0)


def test_contact_normal_sums_in_slices_are_those_of_one_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import planner.stages.ranking as ranking
    from planner.stages.ranking_loops import contact_normal_sums

    rng = np.random.default_rng(6)
    normals = rng.normal(size=(300, 3))
    contact = rng.integers(-1, 300, size=(1000, 16))
    active = rng.random((1000, 16)) < 0.7
    monkeypatch.setenv(threads.THREADS_ENV, "3")
    monkeypatch.setattr(ranking, "PARALLEL_MIN_ROWS", 7)
    several = ranking.contact_normal_sums(contact, active, normals)
    assert np.array_equal(several, contact_normal_sums(contact, active, normals))
    assert several.shape == (1000, 3) and np.abs(several).sum() > 0
