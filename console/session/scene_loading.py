"""Where the console's scenes come from, and what a scene looks like after a pick."""

from __future__ import annotations

from typing import Any

import numpy as np

from planner import Scene
from planner.result import Grasp
from planner.sim.editing import remove_picked
from planner.sources.resolve import GENERATED_PREFIX, parse_generated, resolve_scene
from planner.stages.clustering import Clusters

GENERATED_CAMERA_HEIGHT = 0.8
"""The default cell's camera hangs 0.8 m above its tote floor."""


def load_source(source: str) -> tuple[Scene, Any]:
    """The scene, and for ``generated:SET[:SEED]`` the MuJoCo bin behind it (else None), so
    that picked objects can leave the bin and the rest resettle."""
    if source.startswith(GENERATED_PREFIX):
        from planner.sim.bins import generate_bin

        obj_set, seed = parse_generated(source)
        return generate_bin(obj_set, seed, camera_height=GENERATED_CAMERA_HEIGHT)
    return resolve_scene(source), None


def scene_after_pick(
    scene: Scene, bin_sim: Any, grasp: Grasp, clusters: Clusters | None, seed: int
) -> Scene:
    """``scene`` once the objects under ``grasp``'s active cups are gone: a generated bin
    (``bin_sim``) resettles in MuJoCo and is seen again (``seed`` draws the sensor noise);
    other scenes lose the picked objects' pixels (``clusters`` say which are whose)."""
    if bin_sim is None:
        return remove_picked(scene, grasp, clusters)
    from planner.sim.bins import render_bin
    from planner.sim.editing import objects_under_cups

    ids = np.asarray(scene.truth["object_id"])
    picked = sorted({int(k) - 1 for k in np.unique(ids[objects_under_cups(scene, grasp)]) if k > 0})
    bin_sim.remove(picked)
    return render_bin(
        bin_sim.items,
        bin_sim.poses(),
        bin_sim.present,
        bin_sim.tote,
        np.random.default_rng(seed),
        camera_height=GENERATED_CAMERA_HEIGHT,
        name=scene.name,
    )
