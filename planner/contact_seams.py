"""One surface that the clustering cut in two, held by two cups, counts as one object."""

from __future__ import annotations

import numpy as np

from planner.contact_check import ContactResult
from planner.contact_surface import ContactParams, ContactView, observe

SAME_PLANE = 0.002
"""Metres: two cups' contacts closer than this along the approach lie on one plane."""
SEAM_SAMPLES = 48
"""Samples along the segment between two contacts (about 1 mm apart for a 50 mm pitch)."""
MAX_HOLE = 0.006
"""Metres: the longest run without readings along that segment that is still one surface;
a gap between two objects shows lower surface or, at its two depth edges, a longer run."""
GAP_DROP = 0.006
"""Metres below the shared plane at which a segment sample shows a gap (twice the lip
tolerance: depth noise alone reaches 3 mm on a few of 48 samples)."""


def merge_split_surfaces(
    res: ContactResult, view: ContactView, params: ContactParams
) -> np.ndarray:
    """Cluster labels of the survivors' cups (S, n), with one surface that the clustering cut
    in two counted as one object.

    The clusters are cut wherever the affordance map dips, which also happens on one flat
    carton top, or where an object lies across it. Two active cups with different labels hold
    one object when their contacts lie on one plane (heights along the approach within
    :data:`SAME_PLANE`, both within 6 degrees of square) and the observed surface along the
    segment joining the contacts never drops below it by :data:`GAP_DROP` (a gap between two
    objects shows the lower surface behind it) nor lacks readings for more than
    :data:`MAX_HOLE` (the gap's depth edges); where it rises, an object lies across. Two
    touching objects of exactly one height cannot be told apart from one this way and count
    as one.
    """
    labels = res.label.copy()
    s, n = labels.shape
    if s == 0 or n < 2:
        return labels
    a = res.rotations[:, :, 2]
    base = res.centers + a[:, None, :] * res.lip_height[..., None]
    t = np.linspace(0.0, 1.0, SEAM_SAMPLES + 2)[1:-1]
    square = res.tilt_deg <= 6.0
    for i in range(n):
        for j in range(i + 1, n):
            rows = np.flatnonzero(
                res.active[:, i]
                & res.active[:, j]
                & (labels[:, i] > 0)
                & (labels[:, j] > 0)
                & (labels[:, i] != labels[:, j])
                & square[:, i]
                & square[:, j]
                & (np.abs(res.lip_height[:, i] - res.lip_height[:, j]) <= SAME_PLANE)
            )
            if rows.size == 0:
                continue
            q = (
                base[rows, i, None, :] * (1 - t)[None, :, None]
                + base[rows, j, None, :] * t[None, :, None]
            )
            p, _ = observe(q, view)
            with np.errstate(invalid="ignore"):
                depth_off = np.einsum("rta,ra->rt", p - q, a[rows])
                drops = np.count_nonzero(depth_off > GAP_DROP, axis=1) >= 2
            missing = ~np.isfinite(depth_off)
            run = np.zeros(rows.size, np.int64)
            longest = np.zeros(rows.size, np.int64)
            for k in range(t.size):
                run = np.where(missing[:, k], run + 1, 0)
                longest = np.maximum(longest, run)
            step = np.linalg.norm(base[rows, j] - base[rows, i], axis=1) / (t.size + 1)
            for r in rows[~drops & (longest * step <= MAX_HOLE)]:
                old, new = labels[r, j], labels[r, i]
                labels[r][labels[r] == old] = new
    return labels
