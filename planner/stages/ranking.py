"""Stage 8b: scores J = J_d + J_v + J_o, the two-level sort and optional NMS (paper 5.8,
Algorithm 5)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from planner.compute.cube_grid import cube_grid
from planner.compute.threads import map_concat, map_slices
from planner.geometry.camera import project
from planner.result import rotation_angle
from planner.stages.clustering import Clusters


def _lookup(img: np.ndarray, points: np.ndarray, K: np.ndarray, fill: float) -> np.ndarray:
    """Value of ``img`` at the pixel each (..., 3) point projects to (rounded as np.rint);
    ``fill`` outside the image or behind the camera."""
    from planner.stages.ranking_loops import pixel_values

    flat = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    out = pixel_values(flat, img, np.asarray(K, dtype=np.float64), float(fill))
    return out.reshape(points.shape[:-1])


def _lookup_numpy(img: np.ndarray, points: np.ndarray, K: np.ndarray, fill: float) -> np.ndarray:
    """:func:`_lookup` in numpy, the reference the tests compare it with."""
    uv = project(points, K)
    u = np.rint(np.nan_to_num(uv[..., 0], nan=-1.0)).astype(np.int64)
    v = np.rint(np.nan_to_num(uv[..., 1], nan=-1.0)).astype(np.int64)
    h, w = img.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(u.shape, fill, dtype=np.float64)
    out[inside] = img[v[inside], u[inside]]
    return out


def evaluate(
    centers: np.ndarray,
    active: np.ndarray,
    clusters: Clusters,
    K: np.ndarray,
    cup_labels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Number of objects and (J_d, J_v, J_o) of each candidate.

    ``centers``: (C, n, 3) cup centres, camera frame; ``active``: (C, n) bool.
    ``cup_labels``: (C, n) int, the cluster each cup holds when known better than the label at
    its centre's pixel (the contact stage's majority under the cup's disc); None: that pixel.
    Returns n_obj (C,) int64 and scores (C, 3) float64. A cup whose centre projects off every
    cluster holds no object; a candidate holding none scores 0.
    """
    if cup_labels is None:
        lab = _lookup(clusters.labels, centers, K, 0.0).astype(np.int64) * active
    else:
        lab = np.asarray(cup_labels, dtype=np.int64) * active
    from planner.stages.ranking_loops import object_scores

    found = object_scores(
        np.ascontiguousarray(centers, dtype=np.float64),
        np.ascontiguousarray(lab),
        clusters.labels,
        clusters.distance,
        np.ascontiguousarray(clusters.axis, dtype=np.float64),
        np.asarray(K, dtype=np.float64),
    )
    return _finish_scores(found, lambda rows: (centers[rows], lab[rows]), clusters)


def evaluate_posed(
    rotations: np.ndarray,
    positions: np.ndarray,
    cup_positions: np.ndarray,
    active: np.ndarray,
    clusters: Clusters,
    K: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`evaluate` of the grippers posed at ``rotations`` (C, 3, 3) and ``positions``
    (C, 3) metres with cups at ``cup_positions`` (n, 3), the same answers without the (C, n,
    3) centres of all of them: the compiled loop makes each row's in turn, and only the rows
    with an object under three or more cups get theirs as an array (for numpy's eigh)."""
    from planner.stages.normal_check import cup_centers
    from planner.stages.ranking_loops import posed_object_scores

    rot = np.ascontiguousarray(rotations, dtype=np.float64)
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    cups = np.ascontiguousarray(cup_positions, dtype=np.float64)
    on = np.ascontiguousarray(active)
    axis = np.ascontiguousarray(clusters.axis, dtype=np.float64)
    k = np.asarray(K, dtype=np.float64)

    def run(a: int, b: int) -> tuple[np.ndarray, ...]:
        part = posed_object_scores(
            rot[a:b], pos[a:b], cups, on[a:b], clusters.labels, clusters.distance, axis, k
        )
        # A slice's listed rows count from its start.
        return (*part[:4], part[4] + a, part[5])

    # Row by row: slices of rows in threads give the same answers (planner/compute/threads.py).
    parts = map_slices(run, on.shape[0], PARALLEL_MIN_ROWS)
    found = (
        parts[0]
        if len(parts) == 1
        else tuple(np.concatenate([p[j] for p in parts]) for j in range(6))
    )

    def rows_of(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        centers = cup_centers(rot[rows], pos[rows], cups)
        return centers, _lookup(clusters.labels, centers, K, 0.0).astype(np.int64) * active[rows]

    return _finish_scores(found, rows_of, clusters)


PARALLEL_MIN_ROWS = 8192
"""Fewest rows per thread of the compiled scores (0.05-0.15 us a row for 2-16 cups)."""


def contact_normal_sums(contact: np.ndarray, active: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """:func:`planner.stages.ranking_loops.contact_normal_sums` ((C, n) contacts and active cups,
    (N, 3) normals -> (C, 3) sums) in slices of rows across threads, the same sums: 21 ms in
    the calling thread for the 16-cup array's 370k survivors on `make run`'s bin."""
    from planner.stages.ranking_loops import contact_normal_sums as sums

    contact = np.ascontiguousarray(contact, dtype=np.int64)
    on = np.ascontiguousarray(active)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    return map_concat(
        lambda a, b: sums(contact[a:b], on[a:b], normals), contact.shape[0], PARALLEL_MIN_ROWS
    )


def _finish_scores(
    found: tuple[np.ndarray, ...],
    rows_of: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    clusters: Clusters,
) -> tuple[np.ndarray, np.ndarray]:
    """n_obj and scores from the compiled loop's outputs (``object_scores``), after the
    objects under three or more cups get their alignment. ``rows_of(rows)``: the (R, n, 3)
    centres and (R, n) objects of those rows."""
    n_obj, jd_jv, jo_sum, jo_cnt, need_row, need_cup = found
    if need_row.size:
        # Objects under three or more cups: their principal direction by numpy's eigh, cup by
        # cup.
        held = np.unique(need_row)
        centers, lab = rows_of(held)
        at = np.searchsorted(held, need_row)
        for i in np.unique(need_cup):
            sel = need_cup == i
            rows, local = need_row[sel], at[sel]
            member = lab[local] == lab[local, i][:, None]
            p = _principal_axis(member, centers[local])
            o = clusters.axis[lab[local, i]]
            jo_sum[rows] += np.abs(np.einsum("ca,ca->c", o, p))
            jo_cnt[rows] += 1
    scores = np.zeros((n_obj.shape[0], 3))
    scores[:, :2] = jd_jv
    scores[:, 2] = np.where(jo_cnt > 0, jo_sum / np.maximum(jo_cnt, 1), 0.0)
    return n_obj.astype(np.int64), scores


def _weighted_mean(w: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(C, n) weights and (C, n, 3) points -> (C, 3) weighted means."""
    return np.matmul(w[:, None, :], points)[:, 0, :] / w.sum(axis=1, keepdims=True)


def _principal_axis(member: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(C, 3) unit principal axis (sign arbitrary) of the member points of each candidate:
    (C, n) bool members (three or more each: two are handled in planner/stages/ranking_loops.py),
    (C, n, 3) points.

    In slices of candidates across threads (numpy's matmul and eigh release the GIL; each
    candidate's axis is its own, so the slices give the same values): the 16-cup array's
    eighs on `make run`'s bin took 53 ms in the calling thread."""

    def vectors(a: int, b: int) -> np.ndarray:
        w = member[a:b].astype(np.float64)
        q = points[a:b] - _weighted_mean(w, points[a:b])[:, None, :]
        cov = np.matmul((q * w[:, :, None]).transpose(0, 2, 1), q)
        return np.asarray(np.linalg.eigh(cov)[1])

    stack = map_concat(vectors, member.shape[0], PARALLEL_MIN_AXES)
    # A view of the (C, 3, 3) stack, strided as eigh returns it: einsum sums a contiguous
    # copy in another order, and 1-ulp changes tip ties in the ranking.
    return stack[:, :, 2]


PARALLEL_MIN_AXES = 1024
"""Fewest candidates per slice of :func:`_principal_axis` (eigh takes about 1.4 us a 3x3
matrix here; that bin asks for 16 batches of 0.5-6k, one per cup)."""


def sort_order(
    n_obj: np.ndarray, score: np.ndarray, approach_error_deg: np.ndarray, tie_tol: float
) -> np.ndarray:
    """Indices best first: more objects first (global level), then higher J (local level).

    Within an n_obj group, J is banded in steps of ``tie_tol`` down from the group's best, so
    that scores within ``tie_tol`` of each other tie; a tie goes to the smaller approach error
    (the grasp that approaches square to the surface), then to the higher J.
    """
    if score.size == 0:
        return np.zeros(0, dtype=np.int64)
    top = int(n_obj.max())
    best = np.full(top + 1, -np.inf)
    np.maximum.at(best, n_obj, score)
    band = np.floor((best[n_obj] - score) / tie_tol + 1e-9) if tie_tol > 0 else -score
    if tie_tol > 0 and int(n_obj.min()) >= 0 and np.all(np.isfinite(band)):
        # (n_obj, band) as one small integer, sorted last by numpy's radix sort (16-bit
        # keys): the lexsort's order with two float sorts instead of four keys' sorts
        # (0.13 -> 0.07 s for 358k candidates).
        span = int(band.max()) + 1
        if (top + 1) * span < 2**15:
            group = ((top - n_obj) * span + band.astype(np.int64)).astype(np.int16)
            within = lexsort2(-score, approach_error_deg)
            return within[np.argsort(group[within], kind="stable")]
    return np.lexsort((-score, approach_error_deg, band, -n_obj))


def lexsort2(secondary: np.ndarray, primary: np.ndarray) -> np.ndarray:
    """``np.lexsort((secondary, primary))`` for (N,) float keys: by primary, ties by
    secondary, then by index. numpy's stable sort of floats (a timsort) took 5.7 ms for 56k
    keys where its quicksort takes 2.3; continuous keys rarely tie, so the quicksort's order
    stands and only tied runs are sorted again, by (secondary, index). Where ties abound (a
    synthetic scene's exact normals give 55k of 56k approach errors a twin) that is slower
    than the lexsort, which then runs instead: at once when an evenly spaced sample of 1024
    keys already repeats one in ten."""
    sample = primary[:: max(1, primary.size // 1024)]
    if np.unique(sample).size * 10 < sample.size * 9:
        return np.lexsort((secondary, primary))
    order = np.argsort(primary)
    ranked = primary[order]
    if np.isnan(ranked).any():
        return np.lexsort((secondary, primary))
    tie = ranked[1:] == ranked[:-1]
    n_tied = int(np.count_nonzero(tie))
    if n_tied == 0:
        return order
    if n_tied * 8 > order.size:
        return np.lexsort((secondary, primary))
    member = np.zeros(order.size, dtype=bool)
    member[1:] |= tie
    member[:-1] |= tie
    run = np.cumsum(np.r_[True, ~tie])[member]
    rows = order[member]
    order[member] = rows[np.lexsort((rows, secondary[rows], run))]
    return order


def suppress(
    order: np.ndarray,
    positions: np.ndarray,
    rotations: np.ndarray,
    distance: float,
    angle_deg: float,
) -> np.ndarray:
    """Greedy non-maximum suppression over ``order``: a grasp within ``distance`` metres and
    ``angle_deg`` of a better kept one is folded into it. Returns the kept indices in order."""
    if order.size == 0:
        return order
    cube = distance * (1 + 1e-6)
    grid = cube_grid(positions, cube)
    if grid is not None:  # compiled: one pass, no Python loop over the candidates
        from planner.stages.ranking_loops import greedy_suppress

        lo, dims = grid
        return greedy_suppress(
            np.asarray(order, np.int64),
            np.ascontiguousarray(positions, dtype=np.float64),
            np.ascontiguousarray(rotations, dtype=np.float64),
            distance,
            math.radians(angle_deg),
            lo,
            dims,
            cube,
        )
    tree = cKDTree(positions)
    rank = np.empty(order.size, dtype=np.int64)
    rank[order] = np.arange(order.size)
    suppressed = np.zeros(positions.shape[0], dtype=bool)
    kept = []
    limit = math.radians(angle_deg)
    for idx in order:
        if suppressed[idx]:
            continue
        kept.append(idx)
        near = np.asarray(tree.query_ball_point(positions[idx], distance), dtype=np.int64)
        near = near[rank[near] > rank[idx]]
        if near.size:
            close = rotation_angle(rotations[idx][None], rotations[near]) <= limit + 1e-9
            suppressed[near[close]] = True
    return np.asarray(kept, dtype=np.int64)
