"""One surface that the clustering cut in two, held by two cups, counts as one object."""

from __future__ import annotations

import numpy as np

from planner.contact.check import ContactResult
from planner.contact.surface import ContactParams, ContactView, observe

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
CREASE_STEP = 0.005
"""Metres: on a crease (two faces of one object meeting at an angle) the surface between the
contacts is continuous; a jump of more than this between neighbouring samples with readings is
a step from one object to another."""
CREASE_TILT_DEG = 10.0
"""A crease's cups may each be this far off square (the approach is the mean of two faces)."""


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
    as one. Contacts not on one plane (two faces of one irregular object, each cup within
    :data:`CREASE_TILT_DEG` of square) hold one object when, in addition, the surface between
    never jumps by more than :data:`CREASE_STEP` from one reading to the next: a crease is
    continuous, a step from one object onto another is not.
    """
    labels = res.label.copy()
    s, n = labels.shape
    if s == 0 or n < 2:
        return labels
    a = res.rotations[:, :, 2]
    base = res.centers + a[:, None, :] * res.lip_height[..., None]
    t = np.linspace(0.0, 1.0, SEAM_SAMPLES + 2)[1:-1]
    square = res.tilt_deg <= 6.0
    fair = res.tilt_deg <= CREASE_TILT_DEG
    for i in range(n):
        for j in range(i + 1, n):
            pair = (
                res.active[:, i]
                & res.active[:, j]
                & (labels[:, i] > 0)
                & (labels[:, j] > 0)
                & (labels[:, i] != labels[:, j])
            )
            flat = square[:, i] & square[:, j]
            flat &= np.abs(res.lip_height[:, i] - res.lip_height[:, j]) <= SAME_PLANE
            # Not on one plane: one object only across a crease, continuous and convex.
            crease = ~flat & fair[:, i] & fair[:, j]
            rows = np.flatnonzero(pair & (flat | crease))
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
            ok = ~drops & (longest * step <= MAX_HOLE)
            ok &= ~crease[rows] | (_largest_jump(depth_off) <= CREASE_STEP)
            for r in rows[ok]:
                old, new = labels[r, j], labels[r, i]
                labels[r][labels[r] == old] = new
    return labels


def _largest_jump(depth_off: np.ndarray) -> np.ndarray:
    """(R, T) heights along segments (NaN: no reading) -> (R,) largest change between
    neighbouring samples that have readings (0 with fewer than two)."""
    out = np.zeros(depth_off.shape[0])
    for r, row in enumerate(depth_off):
        seen = row[np.isfinite(row)]
        if seen.size > 1:
            out[r] = float(np.abs(np.diff(seen)).max())
    return out
