"""Compiled inner loops (numba) of the ranking (planner/stages/ranking.py): the scores, per
candidate instead of a dozen (C, n) array temporaries, with the same arithmetic as the numpy
versions they replaced (see :mod:`planner.stages.engines_loops`), and the greedy suppression."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from planner._moved import moved_names
from planner.stages.normal_check_loops import cup_coordinate


@njit(cache=True, inline="always")
def _pixel(p: np.ndarray, K: np.ndarray, h: int, w: int) -> tuple[int, int]:
    """Row and column a point projects to (planner/stages/points.py ``project``, rounded half to
    even as np.rint); (-1, -1) off the image or behind the camera."""
    if not p[2] > 1e-9:
        return -1, -1
    u = np.rint((K[0, 0] * p[0] + K[0, 1] * p[1]) / p[2] + K[0, 2])
    v = np.rint(K[1, 1] * p[1] / p[2] + K[1, 2])
    if u >= 0 and u < w and v >= 0 and v < h:
        return int(v), int(u)
    return -1, -1


@njit(cache=True)
def pixel_values(points: np.ndarray, img: np.ndarray, K: np.ndarray, fill: float) -> np.ndarray:
    """The value of the (h, w) ``img`` at the pixel each of the (P, 3) points projects to
    (:func:`_pixel`), as float64; ``fill`` off the image or behind the camera.
    planner/stages/ranking.py ``_lookup`` did this with a dozen (P,) temporaries."""
    h, w = img.shape
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        row, col = _pixel(points[i], K, h, w)
        out[i] = fill if row < 0 else np.float64(img[row, col])
    return out


@njit(cache=True, nogil=True)
def contact_normal_sums(contact: np.ndarray, active: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(C, n) contact point of each cup, (C, n) active cups, (N, 3) normals -> (C, 3) sum over
    each candidate's cups of its active cups' contact normals, cup by cup from cup 0 as numpy
    adds the (C, n, 3) array of them (0 for an inactive cup), without building that array (it
    took 0.24 s for the 16-cup array's 358k candidates on a bin)."""
    n_c, n_cups = contact.shape
    out = np.zeros((n_c, 3))
    for r in range(n_c):
        for d in range(3):
            acc = normals[max(contact[r, 0], 0), d] if active[r, 0] else 0.0
            for i in range(1, n_cups):
                acc += normals[max(contact[r, i], 0), d] if active[r, i] else 0.0
            out[r, d] = acc
    return out


@njit(cache=True)
def object_scores(
    centers: np.ndarray,
    lab: npt.NDArray[np.int64],
    labels: npt.NDArray[np.int32],
    distance: np.ndarray,
    axis: np.ndarray,
    K: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The per-object part of planner/stages/ranking.py ``evaluate`` for C candidates.

    ``centers``: (C, n, 3) cup centres; ``lab``: (C, n) the object (cluster label) each active
    cup holds, 0 for none or off; ``labels``, ``distance``: the clustering's (H, W) maps;
    ``axis``: (L + 1, 3) each cluster's major axis; ``K``: intrinsics. Per object held (its
    first cup stands for it): d is the distance map at the mean of its cups' centres when that
    pixel is on the object (else 1); with two cups, the alignment |axis . p| of their direction
    p with the object's axis. Objects under three or more cups are listed instead (their
    principal direction comes from numpy's eigh, as before: a square of cups has no preferred
    direction, and another LAPACK would pick another one).

    Returns n_obj (C,), J_d and J_v (C, 2), the alignment sum and count so far (C,), and the
    (row, first cup) of each object under three or more cups.
    """
    n = lab.shape[1]
    # Unused by this path: empty poses.
    rot, pos, active = np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, n), np.bool_)
    return _scores(centers, lab, rot, pos, pos, active, False, labels, distance, axis, K)


@njit(cache=True, nogil=True)
def posed_object_scores(
    rotations: np.ndarray,
    positions: np.ndarray,
    cups: np.ndarray,
    active: np.ndarray,
    labels: np.ndarray,
    distance: np.ndarray,
    axis: np.ndarray,
    K: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`object_scores` of C posed grippers without their (C, n, 3) centres: each row's
    centres C_i = R C0_i + t (planner/stages/normal_check_loops.py ``cup_coordinate``, as
    ``rotate_add``, so the same values) and its cups' objects (the label at each active centre's
    pixel, 0 off the image
    or inactive, as planner/stages/ranking.py ``_lookup``) are made in an (n, 3) scratch. For the
    16-cup array's 370k candidates on a bin the centres alone were 142 MB, written and read
    back. ``rotations``: (C, 3, 3); ``positions``: (C, 3) metres; ``cups``: (n, 3);
    ``active``: (C, n) bool. Returns what :func:`object_scores` does."""
    # Unused by this path: no centres, no objects.
    centers, lab = np.zeros((0, active.shape[1], 3)), np.zeros((0, active.shape[1]), np.int64)
    return _scores(
        centers, lab, rotations, positions, cups, active, True, labels, distance, axis, K
    )


@njit(cache=True, nogil=True)
def _scores(
    centers: np.ndarray,
    lab: np.ndarray,
    rotations: np.ndarray,
    positions: np.ndarray,
    cups: np.ndarray,
    active: np.ndarray,
    posed: bool,
    labels: np.ndarray,
    distance: np.ndarray,
    axis: np.ndarray,
    K: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The loop of :func:`object_scores` (``posed`` false: ``centers`` and ``lab`` given) and
    of :func:`posed_object_scores` (``posed``: made row by row from the rest). One loop for
    both: a helper called per row cost 2.5x its work in reference counts."""
    n_c = lab.shape[0] if not posed else active.shape[0]
    n = lab.shape[1] if not posed else active.shape[1]
    h, w = labels.shape
    n_obj = np.zeros(n_c, np.int64)
    jd_jv = np.zeros((n_c, 2))
    jo_sum = np.zeros(n_c)
    jo_cnt = np.zeros(n_c, np.int64)
    need_row = np.empty(n_c * n, np.int64)
    need_cup = np.empty(n_c * n, np.int64)
    n_need = 0
    d = np.empty(n)
    m = np.empty(3)
    cc = np.empty((n, 3))
    lc = np.zeros(n, np.int64)
    for c in range(n_c):
        if posed:
            for i in range(n):
                for a in range(3):
                    cc[i, a] = cup_coordinate(rotations, c, positions, c, cups, i, a)
                lc[i] = 0
                if active[c, i]:
                    row, col = _pixel(cc[i], K, h, w)
                    if row >= 0:
                        lc[i] = labels[row, col]
        else:
            for i in range(n):
                for a in range(3):
                    cc[i, a] = centers[c, i, a]
                lc[i] = lab[c, i]
        count = 0
        for i in range(n):
            li = lc[i]
            if li <= 0:
                continue
            first = True
            for j in range(i):
                if lc[j] == li:
                    first = False
                    break
            if not first:
                continue
            members = 0
            m[:] = 0.0
            for j in range(n):
                if lc[j] == li:
                    members += 1
                    for a in range(3):
                        m[a] += cc[j, a]
            for a in range(3):
                m[a] /= members
            r, col = _pixel(m, K, h, w)
            at = labels[r, col] if r >= 0 else 0
            d[count] = distance[r, col] if (r >= 0 and at == li) else 1.0
            count += 1
            if members == 2:
                # Two points: their difference is the covariance's only direction (eigh's
                # answer for two coincident points is the last basis vector).
                q0 = cc[i, 0] - m[0]
                q1 = cc[i, 1] - m[1]
                q2 = cc[i, 2] - m[2]
                norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
                if norm > 0:
                    dot = (axis[li, 0] * q0 + axis[li, 1] * q1 + axis[li, 2] * q2) / norm
                else:
                    dot = axis[li, 2]
                jo_sum[c] += abs(dot)
                jo_cnt[c] += 1
            elif members > 2:
                need_row[n_need] = c
                need_cup[n_need] = i
                n_need += 1
        n_obj[c] = count
        if count:
            mean = 0.0
            for t in range(count):
                mean += d[t]
            mean /= count
            var = 0.0
            for t in range(count):
                var += (d[t] - mean) ** 2
            jd_jv[c, 0] = 1.0 - mean
            jd_jv[c, 1] = 1.0 - var / count
    return n_obj, jd_jv, jo_sum, jo_cnt, need_row[:n_need], need_cup[:n_need]


NEIGHBOURS = np.array(
    [(0, 0, 0)]
    + [
        (x, y, z)
        for x in (-1, 0, 1)
        for y in (-1, 0, 1)
        for z in (-1, 0, 1)
        if (x, y, z) != (0, 0, 0)
    ],
    dtype=np.int64,
)
"""The 27 cube offsets around a cube, its own first."""


@njit(cache=True)
def greedy_suppress(
    order: np.ndarray,
    positions: np.ndarray,
    rotations: np.ndarray,
    distance: float,
    limit: float,
    lo: np.ndarray,
    dims: np.ndarray,
    cube: float,
) -> np.ndarray:
    """Greedy non-maximum suppression over ``order`` (planner/stages/ranking.py ``suppress``): a
    grasp within ``distance`` metres (inclusive, as scipy's ball query) and ``limit`` radians
    (plus 1e-9) of a better kept one is folded into it. Taken in rank order, a grasp is kept
    unless a kept one is that close, so only the kept grasps are searched: they are binned as
    they are kept in cubes of ``cube`` (a hair over ``distance``, so that a neighbour lies in
    the 27 cubes around even where rounding puts it on a cube's face) from ``lo`` over
    ``dims``. Returns the kept rows in order."""
    n = order.size
    # arccos(c) <= limit + 1e-9 as c >= cos(limit + 1e-9): one cosine per call instead of an
    # arccos per close pair (the margin, 1.7e-10 in c at 10 deg, dwarfs either's rounding).
    cos_limit = np.cos(limit + 1e-9) if limit + 1e-9 < np.pi else -np.inf
    head = np.full(dims[0] * dims[1] * dims[2], -1, np.int64)
    nxt = np.full(positions.shape[0], -1, np.int64)
    kept = np.empty(n, np.int64)
    n_kept = 0
    r2 = distance * distance
    for r in range(n):
        b = order[r]
        g0 = int(np.floor((positions[b, 0] - lo[0]) / cube))
        g1 = int(np.floor((positions[b, 1] - lo[1]) / cube))
        g2 = int(np.floor((positions[b, 2] - lo[2]) / cube))
        folded = False
        # The grasp's own cube first: most grasps fold into a kept one beside them, and which
        # kept grasp folds it does not matter, only whether one does.
        for o in range(27):
            x, y, z = g0 + NEIGHBOURS[o, 0], g1 + NEIGHBOURS[o, 1], g2 + NEIGHBOURS[o, 2]
            if x < 0 or y < 0 or z < 0 or x >= dims[0] or y >= dims[1] or z >= dims[2]:
                continue
            a = head[(x * dims[1] + y) * dims[2] + z]
            while a >= 0:
                dx = positions[a, 0] - positions[b, 0]
                dy = positions[a, 1] - positions[b, 1]
                dz = positions[a, 2] - positions[b, 2]
                if dx * dx + dy * dy + dz * dz <= r2:
                    tr = 0.0
                    for i in range(3):
                        for j in range(3):
                            tr += rotations[a, i, j] * rotations[b, i, j]
                    if (tr - 1.0) / 2.0 >= cos_limit:
                        folded = True
                        break
                a = nxt[a]
            if folded:
                break
        if folded:
            continue
        kept[n_kept] = b
        n_kept += 1
        q = (g0 * dims[1] + g1) * dims[2] + g2
        nxt[b] = head[q]
        head[q] = b
    return kept[:n_kept]


# The names this module held before the split, for one release (planner/_moved.py).
__getattr__ = moved_names(__name__)
