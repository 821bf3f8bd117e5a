"""The clearance cylinder of the contact stage: observed points inside the space each cup's
bellows and the gripper above it sweep (tote walls, a taller neighbour), looked up in the depth
image like the disc samples (see :mod:`planner.contact.surface`).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from planner.contact.surface import ContactParams, ContactView, observe

CYLINDER_STEP = 0.015
"""Metres between the sampled levels of a cylinder, so that at tilts up to 60 degrees the
projections of neighbouring levels overlap in the image."""

MIN_CYLINDER_HITS = 2
"""Observed points inside a cylinder (or samples of it hidden from the camera) that fail it (a
single one may be a flying pixel)."""

HIDDEN_MARGIN = 0.006
"""Metres a cylinder sample must lie behind the observed surface on its line of sight to count
as hidden (depth noise and the judge's 5 mm clearance)."""

HIDDEN_MIN_SHARE = 0.05
"""Least share of a cylinder's samples hidden for them to count: an occluder hides many, a few
flying pixels in front of it (1 pixel in 60 in the planner fuzzer's spiky scenes) only some."""


def cylinder_hits(
    base: np.ndarray,
    rotations: np.ndarray,
    floor: np.ndarray,
    view: ContactView,
    params: ContactParams,
    compiled: bool = True,
) -> np.ndarray:
    """Observed points inside each cup's clearance cylinder plus the cylinder's samples hidden
    behind an observed surface (when at least :data:`HIDDEN_MIN_SHARE` of them are), (M,) int.

    ``base``: (M, 3) metres, the contact surface under each cup centre; ``rotations``: (M, 3, 3)
    (column 2 the approach); ``floor``: (M,) metres, points this far above the base or less
    belong to the contact surface itself. The cylinder has radius r + margin and reaches
    ``cylinder_height`` up along -approach. Its image footprint is sampled by disc patterns at
    levels every :data:`CYLINDER_STEP` (both divided by ``cylinder_detail``); each sample's pixel
    is tested exactly. ``compiled``: one compiled loop per cup (planner/contact/loops.py),
    else the same in numpy (the reference it is tested against).
    """
    rc = params.cup_radius + params.cylinder_margin
    height = params.cylinder_height
    k = params.cylinder_detail
    n_lev = max(2, math.ceil(k * height / CYLINDER_STEP) + 1)
    xy = _cylinder_pattern(k * params.sectors, n_lev) * np.array([rc, rc, height])
    if compiled:
        from planner.contact.loops import cylinder_counts

        n_inside, n_hidden = cylinder_counts(
            np.ascontiguousarray(base, np.float64),
            np.ascontiguousarray(rotations, np.float64),
            np.ascontiguousarray(floor, np.float64),
            xy,
            view.depth,
            np.asarray(view.K, np.float64),
            rc,
            height,
            HIDDEN_MARGIN,
        )
        return _with_share_rule(n_inside, n_hidden, xy.shape[0])
    q = base[:, None, :] + np.matmul(xy * np.array([1, 1, -1]), rotations.transpose(0, 2, 1))
    p, _ = observe(q, view)
    loc = np.matmul(p - base[:, None, :], rotations)
    up = -loc[..., 2]
    with np.errstate(invalid="ignore"):
        inside = (
            (up > floor[:, None]) & (up < height) & (loc[..., 0] ** 2 + loc[..., 1] ** 2 < rc * rc)
        )
        # A sample the camera cannot see (a surface stands in front of it on its line of
        # sight) may be inside a solid: a cylinder tilted under a taller neighbour's top, or
        # through a wall seen from its inner side, shows no point inside itself.
        hidden = (xy[None, :, 2] > floor[:, None]) & (q[..., 2] > p[..., 2] + HIDDEN_MARGIN)
    return _with_share_rule(
        np.count_nonzero(inside, axis=1), np.count_nonzero(hidden, axis=1), xy.shape[0]
    )


def _with_share_rule(n_inside: np.ndarray, n_hidden: np.ndarray, n_samples: int) -> np.ndarray:
    """Hits: the points inside, plus the hidden samples when they are a share of them (a
    flying pixel in front hides a sample or two; a real occluder hides a share of them)."""
    return np.asarray(
        n_inside + np.where(n_hidden >= HIDDEN_MIN_SHARE * n_samples, n_hidden, 0), np.int64
    )


@lru_cache(maxsize=8)
def _cylinder_pattern(sectors: int, levels: int) -> np.ndarray:
    """(Q, 3) samples of a unit cylinder: (x, y) in radii, z the level in heights, [0, 1]. The
    rim gets a sample per lip sector (a neighbour may reach in by a sliver), the middle ring
    half as many."""
    rings = [np.zeros((1, 2))]
    for rho, k in ((0.5, max(4, sectors // 2)), (1.0, sectors)):
        ang = 2 * math.pi * np.arange(k) / k
        rings.append(rho * np.stack([np.cos(ang), np.sin(ang)], 1))
    disc = np.concatenate(rings)
    lev = np.linspace(0.0, 1.0, levels)
    return np.concatenate([np.column_stack([disc, np.full(len(disc), h)]) for h in lev])
