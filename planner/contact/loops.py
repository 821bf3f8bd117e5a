"""Compiled loops of the contact stage (numba): planner/contact/surface.py ``fit_discs`` one
disc at a time, and planner/contact/cylinder.py ``cylinder_hits`` one cup at a time, instead
of some sixty (M, S) array temporaries per pass. On the real scene with two cups the stage fits
64 to 128 discs of 81 samples per pass; there numpy spent 4 ms a plan on call overhead, most of
the stage's budget of 5 ms. Both look their samples up in the depth image with
:func:`planner.contact.observe_loops.look_up`.

The arithmetic is the numpy version's: the same samples, medians, least-squares planes,
inlier bands, majority label and debiased quadratic lip. The small normal equations (3x3 and
6x6) are solved here by Gauss-Jordan elimination with partial pivoting, as LAPACK's ``gesv``
does for numpy, but without a library call and its copies per disc; sums run in sample order
rather than numpy's pairwise order. Results agree to about 1e-12, and to 1e-7 for a plane
through a few nearly collinear samples at the image border (tests/test_compiled_contact.py
compares them at 1e-6).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from planner.compute.bucket_order import bucket_order
from planner.contact.observe_loops import look_up


@njit(cache=True)
def _median(vals: np.ndarray, n: int) -> float:
    """Median of the first ``n`` values (sorted in place), NaN when ``n`` is 0."""
    if n == 0:
        return np.nan
    for i in range(1, n):  # insertion sort: at most 17 values, most of the time
        v = vals[i]
        j = i - 1
        while j >= 0 and vals[j] > v:
            vals[j + 1] = vals[j]
            j -= 1
        vals[j + 1] = v
    return 0.5 * (vals[(n - 1) // 2] + vals[n // 2])


@njit(cache=True)
def _gauss_jordan(a: np.ndarray, n: int, m: int) -> None:
    """Reduce the augmented (n, n + m) matrix ``a`` in place to [I | A^-1 B] (partial
    pivoting); the normal matrices here are symmetric positive definite, ridged by 1e-12."""
    for col in range(n):
        piv = col
        for i in range(col + 1, n):
            if abs(a[i, col]) > abs(a[piv, col]):
                piv = i
        if piv != col:
            for j in range(n + m):
                t = a[col, j]
                a[col, j] = a[piv, j]
                a[piv, j] = t
        inv_p = 1.0 / a[col, col]
        for j in range(n + m):
            a[col, j] *= inv_p
        for i in range(n):
            if i != col:
                f = a[i, col]
                if f != 0.0:
                    for j in range(n + m):
                        a[i, j] -= f * a[col, j]


@njit(cache=True)
def _plane(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, use: np.ndarray, a: np.ndarray
) -> tuple[float, float, float]:
    """z = alpha x + beta y + gamma by least squares over the samples where ``use``, with the
    numpy version's whisker of ridge; ``a`` is a (3, 4) work buffer."""
    a[:, :] = 0.0
    for s in range(x.shape[0]):
        if use[s]:
            xs, ys, zs = x[s], y[s], z[s]
            a[0, 0] += xs * xs
            a[0, 1] += xs * ys
            a[0, 2] += xs
            a[1, 1] += ys * ys
            a[1, 2] += ys
            a[2, 2] += 1.0
            a[0, 3] += xs * zs
            a[1, 3] += ys * zs
            a[2, 3] += zs
    a[1, 0] = a[0, 1]
    a[2, 0] = a[0, 2]
    a[2, 1] = a[1, 2]
    a[0, 0] += 1e-12
    a[1, 1] += 1e-12
    a[2, 2] += 1e-12
    _gauss_jordan(a, 3, 1)
    return a[0, 3], a[1, 3], a[2, 3]


@njit(cache=True)
def _majority(lab: np.ndarray, on: np.ndarray) -> int:
    """The most frequent non-zero label where ``on`` (the smaller on a tie; 0 when none)."""
    lo, hi = 0, 0
    for s in range(lab.shape[0]):
        if on[s] and lab[s] > 0:
            if lo == 0 or lab[s] < lo:
                lo = lab[s]
            hi = max(hi, lab[s])
    if lo == hi:  # one label (or none) under the disc: most discs, no counting
        return hi
    best, best_n = 0, 0
    for s in range(lab.shape[0]):
        if not on[s] or lab[s] <= 0:
            continue
        n = 0
        for t in range(lab.shape[0]):
            if on[t] and lab[t] == lab[s]:
                n += 1
        if n > best_n or (n == best_n and lab[s] < best):
            best, best_n = lab[s], n
    return best


@njit(cache=True)
def _lip(
    xyz: np.ndarray,
    on: npt.NDArray[np.bool_],
    rim_basis: np.ndarray,
    min_inliers: int,
) -> tuple[float, float, float]:
    """planner/contact/surface.py ``_lip_deformation`` for one disc. ``xyz``: rows 0-2 the
    cup-frame x, y (cup radii) and z (metres) of its (S,) samples, of which ``on`` are fitted;
    ``rim_basis``: (A, 6) the quadratic's terms (0, cos, sin, cos^2, cos sin, sin^2) at the
    rim angles, computed once instead of per disc."""
    x, y, z = xyz[0], xyz[1], xyz[2]
    aug = np.zeros((6, 12))  # [B^T B | I], reduced to [I | (B^T B)^-1]
    bt_b = aug[:, :6]
    bt_z = np.zeros(6)
    row = np.zeros(6)
    cnt = 0
    for s in range(x.shape[0]):
        if not on[s]:
            continue
        cnt += 1
        xs, ys = x[s], y[s]
        row[0], row[1], row[2] = 1.0, xs, ys
        row[3], row[4], row[5] = xs * xs, xs * ys, ys * ys
        for i in range(6):
            bt_z[i] += row[i] * z[s]
            for j in range(6):
                bt_b[i, j] += row[i] * row[j]
    for i in range(6):
        bt_b[i, i] += 1e-12
        aug[i, 6 + i] = 1.0
    _gauss_jordan(aug, 6, 6)
    inv = aug[:, 6:]
    c = np.zeros(6)
    for i in range(6):
        for j in range(6):
            c[i] += inv[i, j] * bt_z[j]
    ss = 0.0
    for s in range(x.shape[0]):
        if not on[s]:
            continue
        xs, ys = x[s], y[s]
        fit = c[0] + c[1] * xs + c[2] * ys + c[3] * xs * xs + c[4] * xs * ys + c[5] * ys * ys
        ss += (z[s] - fit) ** 2
    var = ss / max(cnt - 6, 1)
    if cnt < min_inliers:
        return np.inf, np.inf, np.inf
    whole, curved = 0.0, 0.0
    for k in range(rim_basis.shape[0]):
        v = rim_basis[k]
        # The whole rim height, then its curved part alone (the quadratic terms).
        for part in range(2):
            lo = 1 if part == 0 else 3
            rim = 0.0
            for i in range(lo, 6):
                rim += c[i] * v[i]
            quad = 0.0
            for i in range(lo, 6):
                for j in range(lo, 6):
                    quad += inv[i, j] * v[i] * v[j]
            h = math.sqrt(max(rim * rim - var * quad, 0.0))
            if part == 0:
                whole = max(whole, h)
            else:
                curved = max(curved, h)
    s1, s2 = 0.5 * (c[3] - c[5]), 0.5 * c[4]
    s_var = var * 0.25 * (inv[3, 3] + inv[5, 5] - 2 * inv[3, 5] + inv[4, 4])
    saddle = math.sqrt(max(s1 * s1 + s2 * s2 - s_var, 0.0))
    return whole, curved, saddle / math.sqrt(2.0)


@njit(cache=True)
def disc_fits(
    centers: np.ndarray,
    rotations: np.ndarray,
    depth: np.ndarray,
    labels: np.ndarray,
    K: np.ndarray,
    xy: np.ndarray,
    ring: np.ndarray,
    r: float,
    tol: float,
    band: float,
    lip_from: int,
    curvature: bool,
    rim_basis: np.ndarray,
    min_inliers: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fields of :class:`planner.contact.surface.DiscFit` for M discs, stacked by type:
    (2, M, 3) point and normal; (5, M) roughness, coverage, deformation, curved and lip_rms;
    (3, M) int64 label, foreign and inliers.

    ``centers``: (M, 3) metres, camera frame; ``rotations``: (M, 3, 3) (columns 0, 1 span the
    disc, 2 the approach); ``depth``, ``labels``: (H, W) the view; ``xy``: (S, 2) the disc
    pattern in cup radii and ``ring``: (S,) its ring index; ``r``: cup radius, ``tol``: lip
    tolerance, ``band``: first fit's half band, metres; samples from ``lip_from`` on are the
    lip rings; ``rim_basis``: see :func:`_lip`."""
    m, n_s = centers.shape[0], xy.shape[0]
    vec = np.zeros((2, m, 3))
    real = np.zeros((5, m))
    count = np.zeros((3, m), np.int64)
    # One disc's samples: cup-frame x, y, z, and the inner heights for the median.
    xyz = np.empty((4, n_s))
    x, y, z, vals = xyz[0], xyz[1], xyz[2], xyz[3]
    lab = np.zeros(n_s, np.int64)
    flags = np.zeros((2, n_s), np.bool_)
    seen, use = flags[0], flags[1]
    work = np.empty((3, 4))
    for d in range(m):
        c0, c1, c2 = centers[d, 0], centers[d, 1], centers[d, 2]
        rot = rotations[d]
        n_inner = 0
        n_all = 0
        for s in range(n_s):
            ox, oy = r * xy[s, 0], r * xy[s, 1]
            q0 = c0 + (ox * rot[0, 0] + oy * rot[0, 1])
            q1 = c1 + (ox * rot[1, 0] + oy * rot[1, 1])
            q2 = c2 + (ox * rot[2, 0] + oy * rot[2, 1])
            lab[s] = 0
            seen[s] = False
            x[s] = y[s] = z[s] = np.nan
            found, p0, p1, p2, row, col = look_up(q0, q1, q2, depth, K)
            if not found:
                continue
            lab[s] = labels[row, col]
            e0, e1, e2 = p0 - c0, p1 - c1, p2 - c2
            x[s] = e0 * rot[0, 0] + e1 * rot[1, 0] + e2 * rot[2, 0]
            y[s] = e0 * rot[0, 1] + e1 * rot[1, 1] + e2 * rot[2, 1]
            z[s] = e0 * rot[0, 2] + e1 * rot[1, 2] + e2 * rot[2, 2]
            seen[s] = True
            if ring[s] <= 1:
                vals[n_inner] = z[s]
                n_inner += 1
        z_ref = _median(vals, n_inner)
        if n_inner == 0:
            for s in range(n_s):
                if seen[s]:
                    vals[n_all] = z[s]
                    n_all += 1
            z_ref = _median(vals, n_all)
        for s in range(n_s):
            use[s] = seen[s] and abs(z[s] - z_ref) <= band
        al, be, ga = _plane(x, y, z, use, work)
        # Refit on the samples near the first plane, then the inliers at the tolerance.
        for k in range(2):
            keep = 1.5 * tol if k == 0 else tol
            scale = 1.0 / math.sqrt(1.0 + al * al + be * be)
            cnt = 0
            ss = 0.0
            for s in range(n_s):
                dist = abs(z[s] - (al * x[s] + be * y[s] + ga)) * scale
                use[s] = seen[s] and dist <= keep
                if use[s]:
                    cnt += 1
                    ss += dist * dist
            if k == 0:
                al, be, ga = _plane(x, y, z, use, work)
                real[0, d] = math.sqrt(ss / max(cnt, 1))
        count[2, d] = cnt
        scale = 1.0 / math.sqrt(1.0 + al * al + be * be)
        if cnt >= 3:
            for i in range(3):
                vec[1, d, i] = (al * rot[i, 0] + be * rot[i, 1] - rot[i, 2]) * scale
        best = _majority(lab, use)
        count[0, d] = best
        n_lip, n_foreign = 0, 0
        for s in range(n_s):
            other = lab[s] > 0 and lab[s] != best
            if use[s] and other:
                n_foreign += 1
            if s >= lip_from and use[s] and not other:
                n_lip += 1
        count[1, d] = n_foreign
        real[1, d] = n_lip / (n_s - lip_from)
        for i in range(3):
            vec[0, d, i] = centers[d, i] + ga * rot[i, 2]
        if curvature:
            for s in range(n_s):
                x[s] /= r
                y[s] /= r
            real[2, d], real[3, d], real[4, d] = _lip(xyz, use, rim_basis, min_inliers)
    return vec, real, count


@njit(cache=True)
def cylinder_counts(
    base: np.ndarray,
    rotations: np.ndarray,
    floor: np.ndarray,
    samples: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    rc: float,
    height: float,
    hidden_margin: float,
) -> tuple[np.ndarray, np.ndarray]:
    """planner/contact/cylinder.py ``cylinder_hits`` before its share rule, for M cups: per
    cup, the observed points inside the cylinder and the samples hidden behind an observed
    surface, (M,) int64 each. ``samples``: (Q, 3) the cylinder pattern in metres (x, y across,
    z the height above the base); the rest as there."""
    m, n_q = base.shape[0], samples.shape[0]
    inside = np.zeros(m, np.int64)
    hidden = np.zeros(m, np.int64)
    for d in range(m):
        rot = rotations[d]
        b0, b1, b2 = base[d, 0], base[d, 1], base[d, 2]
        for s in range(n_q):
            sx, sy, sz = samples[s, 0], samples[s, 1], -samples[s, 2]
            q0 = b0 + (sx * rot[0, 0] + sy * rot[0, 1] + sz * rot[0, 2])
            q1 = b1 + (sx * rot[1, 0] + sy * rot[1, 1] + sz * rot[1, 2])
            q2 = b2 + (sx * rot[2, 0] + sy * rot[2, 1] + sz * rot[2, 2])
            found, p0, p1, dd, _, _ = look_up(q0, q1, q2, depth, K)
            if not found:
                continue
            e0, e1, e2 = p0 - b0, p1 - b1, dd - b2
            lx = e0 * rot[0, 0] + e1 * rot[1, 0] + e2 * rot[2, 0]
            ly = e0 * rot[0, 1] + e1 * rot[1, 1] + e2 * rot[2, 1]
            up = -(e0 * rot[0, 2] + e1 * rot[1, 2] + e2 * rot[2, 2])
            if up > floor[d] and up < height and lx * lx + ly * ly < rc * rc:
                inside[d] += 1
            if samples[s, 2] > floor[d] and q2 > dd + hidden_margin:
                hidden[d] += 1
    return inside, hidden


@njit(cache=True)
def set_turns(labels: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The turns of planner/contact/order.py ``interleaved_order`` for H rows of (H, n) int64
    cluster labels and (H, n) bool active cups: the (H,) rows by turn (each set's best, then
    each one's second, ...; ties in row order), each row's set and its rank in its set, all
    int64. A row's set is the OR of one bit per active cup's label (mod 63), numbered as
    ``np.unique`` numbers the ORs. numpy's unique, stable argsort and lexsort took 0.38 ms
    for four cups' 2.6k rows and 1.8 ms for the 16-cup array's 8k."""
    h, n = labels.shape
    key = np.zeros(h, np.int64)
    for i in range(h):
        k = np.int64(0)
        for j in range(n):
            if active[i, j]:
                k |= np.int64(1) << np.int64(labels[i, j] % 63)
        key[i] = k
    group = np.searchsorted(np.unique(key), key).astype(np.int64)
    seen = np.zeros(h, np.int64)
    within = np.empty(h, np.int64)
    for i in range(h):
        within[i] = seen[group[i]]
        seen[group[i]] += 1
    # Rows by rank in their set, ties in row order: the stable counting sort (ranks < h).
    head = bucket_order(within, h)[0]
    return head, group, within
