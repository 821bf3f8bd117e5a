"""The ground-truth seal map of generated scenes: how well a cup of a given radius, approached
along the surface normal (or along a given direction), seals at each pixel of the true depth.

The map is what the planner may be given as its affordance (``--affordance truth``). It is not
what judges a grasp: :mod:`planner.scenes.seal_judge` does that on the true meshes, with the
grasp's own approach. Both use one model, the published lip model of SuctionNet-1Billion
(:mod:`planner.scenes.lip_seal` asks it of the true depth image at every pixel), so that the
map calls sealing what the judge calls sealing. (Until December 2026 the map scored the
footprint's flatness and normal spread, :func:`planner.seal_math.seal_quality`: stricter than
the judge on curved surfaces, so that it refused 43 % of the fruit pixels where a cup seals.)
"""

from __future__ import annotations

from planner.scenes.lip_seal import lip_seal_map

truth_affordance = lip_seal_map
"""``truth_affordance(depth, K, normals, object_id, cup_radius, approach=None)``: (H, W)
float32 in [0, 1], the ground-truth seal affordance on the true (noise-free) depth, the
judge's lip score (:func:`planner.scenes.lip_seal.lip_seal_map`)."""

__all__ = ["truth_affordance"]
