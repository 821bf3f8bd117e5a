"""Compiled loops (numba) of the normal check's bound (planner/stages/normal_bound.py): the normal
groups of the points, the directions each group could pass, those directions per cube and
around it, and the look-up of one cup centre."""

from __future__ import annotations

import numpy as np
from numba import njit

OCTAHEDRAL_BINS = 96
"""Bins per side of the octahedral map that groups the points' normals (about 2.5 deg wide):
finer groups give a tighter bound, and more groups to test against every direction."""


@njit(cache=True)
def direction_bits(
    points: np.ndarray,
    normals: np.ndarray,
    approaches: np.ndarray,
    reach: float,
    cos_tol: float,
    unit_slack: float,
    lo: np.ndarray,
    dims: np.ndarray,
    cube: float,
) -> np.ndarray:
    """Bit d of cube q's words is set when some point in cube q could pass the check for
    approach d of the (D, 3) unit ``approaches``. Points (N, 3) metres fall in cubes of
    ``cube`` metres from ``lo`` over ``dims``. Their (N, 3) normals are grouped by octahedral
    bin; a group could pass for d when its unit mean (rep) is within ``reach`` + the group's
    spread (the largest angle between a member, made unit, and the rep) of -a, a superset by
    the triangle inequality of angles. A normal whose length is off 1 by more than
    ``unit_slack``, or not finite, is tested alone with the check's own expression
    -n . a >= cos_tol. Returns (cubes, ceil(D / 64)) uint64.

    In four compiled loops rather than one loop nest: fused, the last pass took 3x as long (4.9
    against 1.6 ms on a 100k-point bin)."""
    group, rep = _group_normals(normals, unit_slack)
    spread = _spreads(normals, group, rep)
    limit = np.empty(rep.shape[0])
    for g in range(rep.shape[0]):
        limit[g] = np.cos(min(reach + spread[g], np.pi)) - 1e-12
    mask = _group_masks(rep, limit, approaches)
    return _or_masks(points, normals, group, mask, approaches, cos_tol, lo, dims, cube)


@njit(cache=True)
def _group_normals(normals: np.ndarray, unit_slack: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) int64 octahedral group of each (N, 3) normal (-1: not unit within
    ``unit_slack``), and the (G, 3) unit mean of each group."""
    n = normals.shape[0]
    bins = OCTAHEDRAL_BINS
    slot = np.full(bins * bins, -1, np.int64)
    group = np.full(n, -1, np.int64)
    sums = np.zeros((min(n, bins * bins), 3))
    lo2, hi2 = (1.0 - unit_slack) ** 2, (1.0 + unit_slack) ** 2
    n_groups = 0
    for p in range(n):
        x, y, z = normals[p, 0], normals[p, 1], normals[p, 2]
        if not (lo2 <= x * x + y * y + z * z <= hi2):
            continue
        # The octahedral map needs no unit vector: it divides by the L1 norm.
        s = abs(x) + abs(y) + abs(z)
        u, v = x / s, y / s
        if z < 0.0:
            u, v = (1.0 - abs(v)) * np.sign(u), (1.0 - abs(u)) * np.sign(v)
        iu = min(int((u + 1.0) * 0.5 * bins), bins - 1)
        k = iu * bins + min(int((v + 1.0) * 0.5 * bins), bins - 1)
        if slot[k] < 0:
            slot[k] = n_groups
            n_groups += 1
        g = slot[k]
        group[p] = g
        sums[g, 0] += x
        sums[g, 1] += y
        sums[g, 2] += z
    rep = np.zeros((n_groups, 3))
    for g in range(n_groups):
        m = np.sqrt(sums[g, 0] ** 2 + sums[g, 1] ** 2 + sums[g, 2] ** 2)
        if m > 0.0:
            for d in range(3):
                rep[g, d] = sums[g, d] / m
    return group, rep


@njit(cache=True)
def _spreads(normals: np.ndarray, group: np.ndarray, rep: np.ndarray) -> np.ndarray:
    """(G,) radians: the largest angle between a member of each group, made unit, and the
    group's rep."""
    chord = np.zeros(rep.shape[0])
    for p in range(normals.shape[0]):
        g = group[p]
        if g < 0:
            continue
        x, y, z = normals[p, 0], normals[p, 1], normals[p, 2]
        inv = 1.0 / np.sqrt(x * x + y * y + z * z)
        dx, dy, dz = x * inv - rep[g, 0], y * inv - rep[g, 1], z * inv - rep[g, 2]
        chord[g] = max(chord[g], dx * dx + dy * dy + dz * dz)
    out = np.empty(rep.shape[0])
    for g in range(rep.shape[0]):
        out[g] = 2.0 * np.arcsin(min(np.sqrt(chord[g]) / 2.0, 1.0))
    return out


@njit(cache=True)
def _or_masks(
    points: np.ndarray,
    normals: np.ndarray,
    group: np.ndarray,
    mask: np.ndarray,
    approaches: np.ndarray,
    cos_tol: float,
    lo: np.ndarray,
    dims: np.ndarray,
    cube: float,
) -> np.ndarray:
    """(cubes, W) uint64: the OR of the masks of the groups of the points in each cube, and
    the exact bits of the ungrouped points."""
    words = mask.shape[1]
    out = np.zeros((dims[0] * dims[1] * dims[2], words), np.uint64)
    last = np.full(out.shape[0], -2, np.int64)
    for p in range(points.shape[0]):
        # The grid has a cube of margin around the points: every point lies inside.
        q = cube_of(points[p, 0], points[p, 1], points[p, 2], lo, dims, cube)[3]
        g = group[p]
        if g >= 0:
            # Neighbouring pixels mostly share a cube and a group: OR each pair once.
            if last[q] != g:
                last[q] = g
                for w in range(words):
                    out[q, w] |= mask[g, w]
        else:
            _exact_bits(normals[p], approaches, cos_tol, out[q])
    return out


@njit(cache=True)
def _exact_bits(n: np.ndarray, approaches: np.ndarray, cos_tol: float, out: np.ndarray) -> None:
    """ORs into (W,) ``out`` the directions that normal ``n`` (3,) passes, by the check's own
    expression, so that the bound never differs from it."""
    # An unknown normal (zero) passes every direction or none: -n . a is 0.
    if n[0] == 0.0 and n[1] == 0.0 and n[2] == 0.0 and cos_tol > 0.0:
        return
    for d in range(approaches.shape[0]):
        c = -(n[0] * approaches[d, 0] + n[1] * approaches[d, 1] + n[2] * approaches[d, 2])
        if c >= cos_tol:
            out[d >> 6] |= np.uint64(1) << np.uint64(d & 63)


@njit(cache=True)
def _group_masks(rep: np.ndarray, limit: np.ndarray, approaches: np.ndarray) -> np.ndarray:
    """(G, W) uint64: bit d of group g set when -rep_g . a_d >= limit_g, for (G, 3) reps, (G,)
    limits and (D, 3) approaches. A word at a time, from columns: 3.5x the speed of setting
    bits in place."""
    n_dir = approaches.shape[0]
    words = (n_dir + 63) // 64
    ax, ay, az = approaches[:, 0].copy(), approaches[:, 1].copy(), approaches[:, 2].copy()
    mask = np.zeros((rep.shape[0], words), np.uint64)
    for g in range(rep.shape[0]):
        rx, ry, rz, lim = rep[g, 0], rep[g, 1], rep[g, 2], limit[g]
        for w in range(words):
            acc = np.uint64(0)
            for b in range(min(64, n_dir - 64 * w)):
                d = 64 * w + b
                if -(rx * ax[d] + ry * ay[d] + rz * az[d]) >= lim:
                    acc |= np.uint64(1) << np.uint64(b)
            mask[g, w] = acc
    return mask


@njit(cache=True)
def dilate(bits: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """OR of each cube's words with those of its 26 neighbours: (cubes, W) uint64 -> the same
    shape. Only cubes with a bit spread theirs, so a surface's few thousand cubes cost that
    many scatters, not passes over the whole box of cubes."""
    out = bits.copy()
    n_w = bits.shape[1]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for q in range(bits.shape[0]):
        empty = True
        for w in range(n_w):
            if bits[q, w] != 0:
                empty = False
        if empty:
            continue
        x, y, z = q // (ny * nz), (q // nz) % ny, q % nz
        for i in range(max(x - 1, 0), min(x + 2, nx)):
            for j in range(max(y - 1, 0), min(y + 2, ny)):
                for k in range(max(z - 1, 0), min(z + 2, nz)):
                    t = (i * ny + j) * nz + k
                    for w in range(n_w):
                        out[t, w] |= bits[q, w]
    return out


@njit(cache=True, inline="always")
def may_pass(
    c: np.ndarray, column: int, words: np.ndarray, lo: np.ndarray, dims: np.ndarray, cube: float
) -> bool:
    """Whether the bound leaves a cup centred at ``c`` (3,) able to pass for direction
    ``column``: False means no point within contact_tol of ``c`` passes."""
    q = cube_of(c[0], c[1], c[2], lo, dims, cube)[3]
    if q < 0:
        return False
    return (words[q, column >> 6] >> np.uint64(column & 63)) & np.uint64(1) != 0


@njit(cache=True, inline="always")
def cube_of(
    x: float, y: float, z: float, lo: np.ndarray, dims: np.ndarray, cube: float
) -> tuple[int, int, int, int]:
    """The cube (g0, g1, g2) holding the point (x, y, z) metres, in cubes of ``cube`` metres
    from ``lo`` over ``dims``, and its row-major linear index (-1 outside the grid)."""
    g0 = int(np.floor((x - lo[0]) / cube))
    g1 = int(np.floor((y - lo[1]) / cube))
    g2 = int(np.floor((z - lo[2]) / cube))
    if 0 <= g0 < dims[0] and 0 <= g1 < dims[1] and 0 <= g2 < dims[2]:
        return g0, g1, g2, (g0 * dims[1] + g1) * dims[2] + g2
    return g0, g1, g2, -1
