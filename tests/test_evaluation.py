"""The evaluation judges grasps on the true meshes, not on any map the planner saw."""

from __future__ import annotations

import numpy as np
import pytest
from grasp_helpers import two_cup_grasp

from planner import Gripper, PlannerConfig
from planner.geometry.camera import backproject
from planner.result import Grasp
from planner.scene import Scene
from planner.sim.bins import generate_bin
from planner.sim.evaluation import evaluate_grasp, evaluate_scenes, summarize


@pytest.fixture(scope="module")
def bins() -> list[Scene]:
    return [generate_bin("boxes", seed, n_objects=4, width=320, height=240)[0] for seed in (21, 22)]


def one_cup_grasp(centre: np.ndarray, approach: np.ndarray) -> Grasp:
    """A single-cup grasp of the two-cup gripper at ``centre`` (3,) along ``approach`` (3,)."""
    z = approach / np.linalg.norm(approach)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    centres = np.stack([centre, centre + R @ [0.05, 0.0, 0.0]])
    return two_cup_grasp(centre, R, centres, (True, False), "single")


def edge_point(scene: Scene) -> np.ndarray:
    """A point on an object's top edge: a true-depth pixel whose right neighbour 3 px away is
    at least 3 cm deeper (a drop the lip cannot follow)."""
    d, ids = scene.truth["depth"], scene.truth["object_id"]
    drop = (d[:, 3:] - d[:, :-3] > 0.03) & (ids[:, :-3] > 0)
    rows, cols = np.nonzero(drop)
    k = len(rows) // 2
    return backproject(float(rows[k]), float(cols[k]), float(d[rows[k], cols[k]]), scene.K)


def test_eval_on_two_bins_uses_the_judge(bins: list[Scene]) -> None:
    g = Gripper.load("two_cup")
    rows, cups = evaluate_scenes(bins, g, PlannerConfig())
    assert len(rows) == 2 and cups
    assert all(c.reason != "map" for c in cups)  # every cup has the judge's reason
    s = summarize("boxes two_cup truth", rows, cups)
    assert s["seal_by"] == "judge"
    assert s["seal_rate"] == pytest.approx(np.mean([c.seals for c in cups]), abs=1e-3)


def test_a_cup_over_an_edge_is_not_sealing(bins: list[Scene]) -> None:
    scene = bins[0]
    g = Gripper.load("two_cup")
    grasp = one_cup_grasp(edge_point(scene), np.array([0.0, 0.0, 1.0]))
    (cup,), n_true = evaluate_grasp(scene, grasp, g)
    assert not cup.seals and cup.seal_score == 0
    assert cup.reason == "lip over an edge"
    assert n_true >= 1


def test_the_planners_map_does_not_change_the_verdict(bins: list[Scene]) -> None:
    """Circularity check: a map that calls everything perfect changes nothing."""
    scene = bins[0]
    g = Gripper.load("two_cup")
    grasp = one_cup_grasp(edge_point(scene), np.array([0.0, 0.0, 1.0]))
    liar = scene.with_affordance(np.ones(scene.shape, np.float32))
    (a,), _ = evaluate_grasp(scene, grasp, g)
    (b,), _ = evaluate_grasp(liar, grasp, g)
    assert b.affordance == 1.0 and (a.seals, a.seal_score, a.reason) == (
        b.seals,
        b.seal_score,
        b.reason,
    )
