"""Compiled nearest-point search (numba) of the normal check (planner/stages/normal_check.py),
and the cup centres R C0 + t it checks (``rotate_add``, ``cup_coordinate``: the ranking's
scores make their centres with the same sums).

Each active cup's centre looks for its nearest affordable point among the points binned in
cubes (``PointBins``): the centre's own cube first, then only the cubes nearer than the best
point so far. A candidate stops at its first failing cup, and a cup that the bound
(planner/stages/normal_bound.py) rules out fails without the search. The answers are the same,
element for element, as those of the KD-tree check (``check_normals``), which the tests
compare them with, but for points at exactly one distance from a centre (which measured depth
hardly ever gives): of those the search takes the lowest original index whatever the cubes,
where scipy's tree takes any (tests/test_normal_check.py checks the rule on a lattice).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.stages.normal_bound_loops import cube_of, may_pass

INF_BITS = np.int64(0x7FF0000000000000)
"""The bits of +inf as int64: above those of every finite non-negative double."""


@njit(cache=True, inline="always")
def _squared_distances(
    c: np.ndarray, columns: np.ndarray, s0: int, s1: int, buf: np.ndarray, bits: np.ndarray
) -> np.int64:
    """Writes the squared distances (metres^2) from ``c`` (3,) to the points s0..s1 of the
    (3, N) ``columns`` into ``buf``, and returns the least of them as int64 bits (``bits`` is
    ``buf`` viewed as int64; :data:`INF_BITS` for none).

    Why it is written this way: both loops are vectorised (8 doubles a step), and the plain
    loop a point at a time was not. numba checks each signed index for wrap-around (a
    negative index counts from the end), and that check kept LLVM from vectorising; an
    unsigned index has none. LLVM does not vectorise a floating-point minimum without
    fast-math flags on the whole function, but the bits of non-negative doubles order as
    int64 do, and an integer minimum it vectorises. Each distance is summed as
    ``dx*dx + dy*dy + dz*dz`` with no fused multiply-add, as before, so the values and the
    answers are the same (the KD-tree tests). The real scene with two cups: 6.7 -> 5.2 ms
    for the check's loop, one thread; 16 cups 191 -> 154-174 ms."""
    n = np.uint64(s1 - s0)
    first = np.uint64(s0)
    xs, ys, zs = columns[0], columns[1], columns[2]
    c0, c1, c2 = c[0], c[1], c[2]
    for k in range(n):
        dx = xs[first + k] - c0
        dy = ys[first + k] - c1
        dz = zs[first + k] - c2
        buf[k] = dx * dx + dy * dy + dz * dz
    least = INF_BITS
    for k in range(n):
        v = bits[k]
        least = v if v < least else least
    return least


@njit(cache=True)
def _scan(
    c: np.ndarray,
    columns: np.ndarray,
    s0: int,
    s1: int,
    best: float,
    best_j: int,
    buf: np.ndarray,
    bits: np.ndarray,
    order: np.ndarray,
) -> tuple[float, int]:
    """Nearest of the points s0..s1 (sorted by cube; (3, N) ``columns``) to ``c`` if nearer
    than ``best`` (squared metres); of two at one distance (which measured data hardly ever
    shows) the one with the lower original index (``order``: each sorted point's), so that
    the answer does not depend on the cubes. ``buf`` and ``bits``: scratch for a run, a
    float64 array and its int64 view, one element longer than the longest run.

    The run's least distance first (vectorised), and its index only when it can beat or tie
    ``best``: most runs of the cubes around the centre's hold nothing nearer."""
    least = _squared_distances(c, columns, s0, s1, buf, bits)
    n = np.uint64(s1 - s0)
    buf[n] = best
    if least > bits[n] or (least == bits[n] and best_j < 0):
        return best, best_j
    # The first point at the least distance: within a run the sort kept the original order,
    # so this is the lowest original index of a tie there.
    k = np.uint64(0)
    while bits[k] != least:
        k += np.uint64(1)
    rb, rj = float(buf[k]), s0 + int(np.int64(k))
    if rb < best or (rb == best and best_j >= 0 and order[rj] < order[best_j]):
        return rb, rj
    return best, best_j


@njit(cache=True)
def _gap(c: float, start: float, cell: float) -> float:
    """Distance along one axis from ``c`` to the cube [start, start + cell]."""
    if c < start:
        return start - c
    if c > start + cell:
        return c - start - cell
    return 0.0


@njit(cache=True, inline="always")
def _cubes_within(
    c: np.ndarray, r: float, lo: np.ndarray, dims: np.ndarray, cell: float
) -> tuple[int, int, int, int, int, int]:
    """The ranges [x0, x1) x [y0, y1) x [z0, z1) of the cubes that the ball of radius ``r``
    metres around ``c`` (3,) reaches, clipped to the grid."""
    x0 = max(int(np.floor((c[0] - r - lo[0]) / cell)), 0)
    x1 = min(int(np.floor((c[0] + r - lo[0]) / cell)) + 1, dims[0])
    y0 = max(int(np.floor((c[1] - r - lo[1]) / cell)), 0)
    y1 = min(int(np.floor((c[1] + r - lo[1]) / cell)) + 1, dims[1])
    z0 = max(int(np.floor((c[2] - r - lo[2]) / cell)), 0)
    z1 = min(int(np.floor((c[2] + r - lo[2]) / cell)) + 1, dims[2])
    return x0, x1, y0, y1, z0, z1


@njit(cache=True, nogil=True)
def nearest_checks(
    orientation: np.ndarray,
    tcp: np.ndarray,
    mask: np.ndarray,
    rotations: np.ndarray,
    cup_positions: np.ndarray,
    columns: np.ndarray,
    normals: np.ndarray,
    order: np.ndarray,
    starts: np.ndarray,
    probes: np.ndarray,
    longest_run: int,
    lo: np.ndarray,
    dims: np.ndarray,
    cell: float,
    contact_tol: float,
    cos_tol: float,
    min_cups: int,
    relax: bool,
    bound: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float],
    cells: tuple[np.ndarray, np.ndarray, float],
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, int]:
    """The normal check's per-cup verdicts for C candidates, as ``check_normals`` finds them.

    ``orientation``: (C,); ``tcp``: (C, 3) metres (see ``cells``); ``mask``: (C,) active cups;
    ``rotations``: (K, 3, 3); ``cup_positions``: (n, 3). ``columns`` (3, N) are the x, y and z
    of the affordable points sorted by cube (cubes of ``cell`` metres from ``lo`` over
    ``dims``), ``order`` their original indices and ``starts`` (cubes + 1,) where each cube's
    run begins, ``probes`` (cubes,) each cube's point nearest its centre (:func:`cube_probes`),
    ``longest_run`` the most points a cube holds;
    ``normals`` (N, 3) are in the original order. The nearest point within
    ``contact_tol`` (strictly, as scipy's KD-tree) must have a normal with
    -n . approach >= ``cos_tol``. ``bound``: the
    words, column, lo, dims and cube of a :class:`planner.stages.normal_bound.NormalBound` (no
    words: none); a cup it rules out fails without its nearest-point search. ``cells``: the
    (C, 3) int64 TCP cells, the grid's (3,) origin and voxel size (metres), from which each
    TCP is made as ``VoxelGrid.centers`` makes it (for 2.3M 16-cup candidates the (C, 3)
    centres took 34 ms to make and 55 MB), with ``tcp`` then (0, 3); or no cells, then
    ``tcp`` gives the TCPs.

    ``out``: the verdicts, written here: ok (C, n) (a checked cup passed) and failed (C, n)
    (a checked cup failed) bool, both given False; alive (C,), given True; no_contact (C,)
    (a checked cup touched nothing), given False. The caller makes them once for all the
    slices that threads check (planner/stages/normal_check.py): each slice's own, joined afterwards,
    made and copied 16 MB for 512k 16-cup candidates.

    Returns contact (A, n) int64 of the A candidates left alive, in order (-1: none or not
    checked, and unspecified for a failed cup, whose contact the check does not keep), and
    how many cups the bound failed. Only alive rows get a contact row: a (C, n) one filled
    with -1 for all took 8 ms of every chunk of 246k 16-cup candidates, most of which die
    at their first cup.
    """
    words, column, b_lo, b_dims, b_cube = bound
    use_bound = words.shape[0] > 0
    tcp_cell, origin, voxel = cells
    from_cells = tcp_cell.shape[0] > 0
    tp = np.empty((1, 3))
    n_c = orientation.size
    n_cups = cup_positions.shape[0]
    # Row ``slot`` is the next alive candidate's; a dropped candidate's row is reused, so
    # the pages beyond the survivors' are never touched.
    contact = np.empty((n_c, n_cups), np.int64)
    slot = 0
    ok, failed, alive, no_contact = out
    tol2 = contact_tol * contact_tol
    ruled_out = 0
    c = np.empty(3)
    # Scratch for the scans: a run's squared distances, and one more slot for the best.
    buf = np.empty(longest_run + 1)
    bits = buf.view(np.int64)
    binned = (columns, starts, probes, lo, dims, cell)
    for r in range(n_c):
        o = orientation[r]
        a0, a1, a2 = rotations[o, 0, 2], rotations[o, 1, 2], rotations[o, 2, 2]
        for d in range(3):
            tp[0, d] = (
                origin[d] + (np.float64(tcp_cell[r, d]) + 0.5) * voxel if from_cells else tcp[r, d]
            )
        n_active = 0
        for i in range(n_cups):
            if (mask[r] >> i) & 1:
                n_active += 1
        n_ok = 0
        seen = 0
        for i in range(n_cups):
            contact[slot, i] = -1
        for i in range(n_cups):
            if not (mask[r] >> i) & 1:
                continue
            seen += 1
            for d in range(3):
                c[d] = cup_coordinate(rotations, o, tp, 0, cup_positions, i, d)
            if use_bound and not may_pass(c, column[o], words, b_lo, b_dims, b_cube):
                # Fails either way; the search would only have said why.
                ruled_out += 1
                failed[r, i] = True
                if not touches(c, binned, tol2, buf, bits):
                    no_contact[r] = True
                if relax and n_ok + (n_active - seen) >= min_cups:
                    continue
                alive[r] = False
                break
            best, best_j = tol2, -1
            g0, g1, g2, q = cube_of(c[0], c[1], c[2], lo, dims, cell)
            # The cube holding the centre first: its nearest point bounds the search at once.
            if q >= 0:
                best, best_j = _scan(
                    c, columns, starts[q], starts[q + 1], best, best_j, buf, bits, order
                )
            # Only cubes within the best distance so far can hold a nearer point, or one as
            # near with a lower index (a cube exactly that far is searched for the tie).
            x0, x1, y0, y1, z0, z1 = _cubes_within(c, np.sqrt(best), lo, dims, cell)
            for x in range(x0, x1):
                gx = _gap(c[0], lo[0] + x * cell, cell)
                for y in range(y0, y1):
                    gy = _gap(c[1], lo[1] + y * cell, cell)
                    if gx * gx + gy * gy > best:
                        continue
                    for z in range(z0, z1):
                        if x == g0 and y == g1 and z == g2:
                            continue
                        gz = _gap(c[2], lo[2] + z * cell, cell)
                        if gx * gx + gy * gy + gz * gz > best:
                            continue
                        q = (x * dims[1] + y) * dims[2] + z
                        best, best_j = _scan(
                            c, columns, starts[q], starts[q + 1], best, best_j, buf, bits, order
                        )
            if best_j >= 0:
                best_j = order[best_j]
            good = False
            if best_j >= 0:
                contact[slot, i] = best_j
                cos = -(normals[best_j, 0] * a0 + normals[best_j, 1] * a1 + normals[best_j, 2] * a2)
                good = cos >= cos_tol
            else:
                no_contact[r] = True
            ok[r, i] = good
            if good:
                n_ok += 1
            else:
                failed[r, i] = True
            if relax:
                if n_ok + (n_active - seen) < min_cups:
                    alive[r] = False
                    break
            elif not good:
                alive[r] = False
                break
        if alive[r]:
            slot += 1
    return contact[:slot].copy(), ruled_out


@njit(cache=True)
def touches(
    c: np.ndarray,
    binned: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float],
    tol2: float,
    buf: np.ndarray,
    bits: np.ndarray,
) -> bool:
    """Whether any of the ``binned`` points (planner/stages/normal_check.py ``PointBins``: (3, N)
    columns, starts, probes, lo, dims, cell) lies within sqrt(tol2) metres of ``c`` (strictly,
    as the nearest-point search): the probe of the own cube first (:func:`cube_probes`, one
    distance: a cup the bound rules out mostly sits on a surface through its cube, near the
    probe, and the scans took as long as a search), then the own cube, then the cubes the ball
    reaches, and the first run with a point within it ends it. ``buf``, ``bits``: the scans'
    scratch (``_scan``)."""
    columns, starts, probes, lo, dims, cell = binned
    buf[0] = tol2
    limit = bits[0]
    g0, g1, g2, q = cube_of(c[0], c[1], c[2], lo, dims, cell)
    if q >= 0:
        j = probes[q]
        if j >= 0:
            dx = columns[0, j] - c[0]
            dy = columns[1, j] - c[1]
            dz = columns[2, j] - c[2]
            if dx * dx + dy * dy + dz * dz < tol2:
                return True
        # Cubes of half contact_tol (a dense cloud): any point in the own cube is within
        # its diagonal, 0.87 contact_tol.
        if starts[q + 1] > starts[q] and 3.0 * cell * cell < 0.99 * tol2:
            return True
        if _squared_distances(c, columns, starts[q], starts[q + 1], buf, bits) < limit:
            return True
    x0, x1, y0, y1, z0, z1 = _cubes_within(c, np.sqrt(tol2), lo, dims, cell)
    for x in range(x0, x1):
        gx = _gap(c[0], lo[0] + x * cell, cell)
        for y in range(y0, y1):
            gy = _gap(c[1], lo[1] + y * cell, cell)
            if gx * gx + gy * gy >= tol2:
                continue
            for z in range(z0, z1):
                if x == g0 and y == g1 and z == g2:
                    continue
                gz = _gap(c[2], lo[2] + z * cell, cell)
                if gx * gx + gy * gy + gz * gz >= tol2:
                    continue
                q = (x * dims[1] + y) * dims[2] + z
                if _squared_distances(c, columns, starts[q], starts[q + 1], buf, bits) < limit:
                    return True
    return False


@njit(cache=True)
def cube_probes(
    columns: np.ndarray, starts: np.ndarray, lo: np.ndarray, dims: np.ndarray, cell: float
) -> np.ndarray:
    """(cubes,) int64: in each cube (``starts`` over the (3, N) sorted ``columns``, cubes of
    ``cell`` metres from ``lo`` over ``dims``) the point nearest the cube's centre (the first
    of a tie), -1 for an empty cube."""
    n_cubes = starts.size - 1
    out = np.full(n_cubes, -1, np.int64)
    ny, nz = dims[1], dims[2]
    for q in range(n_cubes):
        if starts[q] == starts[q + 1]:
            continue
        cx = lo[0] + (q // (ny * nz) + 0.5) * cell
        cy = lo[1] + ((q // nz) % ny + 0.5) * cell
        cz = lo[2] + (q % nz + 0.5) * cell
        best = np.inf
        for s in range(starts[q], starts[q + 1]):
            d2 = (columns[0, s] - cx) ** 2 + (columns[1, s] - cy) ** 2 + (columns[2, s] - cz) ** 2
            if d2 < best:
                best = d2
                out[q] = s
    return out


@njit(cache=True)
def rotate_add(rotations: np.ndarray, positions: np.ndarray, cups: np.ndarray) -> np.ndarray:
    """C_i = R C0_i + t for (C, 3, 3) rotations, (C, 3) positions and (n, 3) cups: (C, n, 3).
    A (3C, 3) x (3, n) product with k = 3 leaves BLAS idle and the transposed copy costs
    more than the arithmetic; this writes each centre once."""
    n_c, n = rotations.shape[0], cups.shape[0]
    out = np.empty((n_c, n, 3))
    for c in range(n_c):
        for i in range(n):
            for d in range(3):
                out[c, i, d] = cup_coordinate(rotations, c, positions, c, cups, i, d)
    return out


@njit(cache=True, inline="always")
def cup_coordinate(
    rotations: np.ndarray,
    k: int,
    positions: np.ndarray,
    c: int,
    cups: np.ndarray,
    i: int,
    d: int,
) -> float:
    """Coordinate ``d`` of cup ``i``'s centre with rotation ``k`` and position ``c``:
    (R_k C0_i + t_c)_d, summed in this order wherever a centre is made, so that every path
    gives the same values. (A pose's rotation and position share a row, except in the normal
    check, which indexes the orientations' rotations by each candidate's orientation.)"""
    return (
        rotations[k, d, 0] * cups[i, 0]
        + rotations[k, d, 1] * cups[i, 1]
        + rotations[k, d, 2] * cups[i, 2]
        + positions[c, d]
    )
