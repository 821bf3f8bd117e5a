"""Editing scenes: take picked objects out, as a simulated pick does."""

from __future__ import annotations

import numpy as np

from planner.geometry.camera import project
from planner.result import Grasp
from planner.scene import Scene
from planner.stages.clustering import Clusters


def objects_under_cups(scene: Scene, grasp: Grasp, clusters: Clusters | None = None) -> np.ndarray:
    """(H, W) bool mask of what the active cups hold: ground-truth objects when the scene has
    them, else the planner's clusters under the cups."""
    uv = np.rint(project(grasp.cup_centers[grasp.active], scene.K)).astype(np.int64)
    h, w = scene.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    uv = uv[inside]
    if "object_id" in scene.truth:
        ids = np.asarray(scene.truth["object_id"])
        picked = {int(ids[v, u]) for u, v in uv} - {0, -1}
        return np.isin(ids, list(picked))
    if clusters is None:
        return np.zeros(scene.shape, dtype=bool)
    labels = {int(clusters.labels[v, u]) for u, v in uv} - {0}
    return np.isin(clusters.labels, list(labels))


def remove_picked(scene: Scene, grasp: Grasp, clusters: Clusters | None = None) -> Scene:
    """The scene after the objects under the active cups were lifted out: their pixels show
    the floor behind (the deepest reading in the image) and have no affordance."""
    mask = objects_under_cups(scene, grasp, clusters)
    if not mask.any():
        return scene
    depth = scene.depth.copy()
    valid = depth > 0
    floor = float(np.percentile(depth[valid], 99)) if valid.any() else 0.0
    depth[mask] = floor
    aff = scene.affordance.copy()
    aff[mask] = 0.0
    truth = dict(scene.truth)
    if "object_id" in truth:
        ids = np.asarray(truth["object_id"]).copy()
        ids[mask] = 0
        truth["object_id"] = ids
        if "present" in truth:
            # The true meshes of the picked objects leave the scene too (the seal judge's view).
            present = np.asarray(truth["present"], dtype=bool).copy()
            for label in np.unique(np.asarray(scene.truth["object_id"])[mask]):
                if 0 < label <= len(present):
                    present[label - 1] = False
            truth["present"] = present
    return Scene(depth, scene.K, aff, scene.color, scene.T_world_camera, scene.name, truth)
