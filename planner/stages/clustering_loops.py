"""Compiled loops (numba) of the object clustering (planner/stages/clustering.py): the affordable
pixels' node image, its connected components, the clusters' moments and the label and distance
images, each in a pass or two instead of numpy's scatters and array temporaries; the same
values as the numpy versions they replaced."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def pixel_nodes(pixels: np.ndarray) -> tuple[np.ndarray, int, int]:
    """The node image of N >= 1 pixels ((N, 2) int64 rows and columns): over their bounding
    box, (h, w) int64 holding each pixel's index and -1 elsewhere, and the box's first row and
    column. numpy took 0.6 ms for a bin's 47k pixels (strided bounds, a fill, a scatter)."""
    r0, r1 = pixels[0, 0], pixels[0, 0]
    c0, c1 = pixels[0, 1], pixels[0, 1]
    for j in range(pixels.shape[0]):
        r0, r1 = min(r0, pixels[j, 0]), max(r1, pixels[j, 0])
        c0, c1 = min(c0, pixels[j, 1]), max(c1, pixels[j, 1])
    w = c1 - c0 + 1
    node = np.full((r1 - r0 + 1, w), -1, np.int64)
    flat = node.ravel()
    for j in range(pixels.shape[0]):
        flat[(pixels[j, 0] - r0) * w + (pixels[j, 1] - c0)] = j
    return node, r0, c0


@njit(cache=True, nogil=True)
def cluster_images(
    pixels: np.ndarray, lab: np.ndarray, dist: np.ndarray, h: int, w: int
) -> tuple[np.ndarray, np.ndarray]:
    """The (h, w) label image (int32, 0 off every cluster) and distance image (float32, 1 off
    every cluster) of N points at (N, 2) int64 pixels with (N,) labels and distances; points
    labelled 0 (noise) leave their pixels as they are."""
    labels = np.zeros((h, w), np.int32)
    distance = np.ones((h, w), np.float32)
    for j in range(lab.size):
        if lab[j] > 0:
            labels[pixels[j, 0], pixels[j, 1]] = lab[j]
            distance[pixels[j, 0], pixels[j, 1]] = dist[j]
    return labels, distance


@njit(cache=True, nogil=True)
def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@njit(cache=True, nogil=True)
def pixel_components(node: np.ndarray, depth: np.ndarray, gap: Any, n: int) -> np.ndarray:
    """Connected components of the ``n`` nodes of a (h, w) pixel grid (``node``: the node of
    each pixel, -1 for none) over 4-neighbours whose depths differ by at most ``gap`` metres:
    (n,) component ids numbered in the order of each component's lowest node, as scipy's
    ``connected_components`` numbers them (union-find instead of a sparse graph)."""
    h, w = node.shape
    parent = np.arange(n)
    for r in range(h):
        for c in range(w):
            a = node[r, c]
            if a < 0:
                continue
            for dr, dc in ((0, 1), (1, 0)):
                rr, cc = r + dr, c + dc
                if rr >= h or cc >= w:
                    continue
                b = node[rr, cc]
                if b < 0 or not abs(depth[r, c] - depth[rr, cc]) <= gap:
                    continue
                ra, rb = _root(parent, a), _root(parent, b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    comp = np.empty(n, np.int64)
    label = np.full(n, -1, np.int64)
    nxt = 0
    for i in range(n):
        root = _root(parent, i)
        if label[root] < 0:
            label[root] = nxt
            nxt += 1
        comp[i] = label[root]
    return comp


@njit(cache=True, nogil=True)
def cluster_moments(
    lab: np.ndarray, points: np.ndarray, n_lab: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-label statistics of (N, 3) points with (N,) labels in [0, n_lab): (L,) sizes,
    (L, 3) centroids, (N,) each point's distance to its centroid divided by its label's
    largest (0 where that is 0) and (L, 3, 3) covariances (divided by the size). The sums run
    in point order as ``np.bincount`` runs them, so the figures are the numpy version's
    (planner/stages/clustering.py), in two passes instead of twenty array temporaries."""
    n = lab.size
    size = np.zeros(n_lab, np.int64)
    sums = np.zeros((n_lab, 3))
    for j in range(n):
        size[lab[j]] += 1
        for d in range(3):
            sums[lab[j], d] += points[j, d]
    centroid = np.empty((n_lab, 3))
    for k in range(n_lab):
        for d in range(3):
            centroid[k, d] = sums[k, d] / max(size[k], 1)
    dist = np.empty(n)
    dmax = np.zeros(n_lab)
    cov = np.zeros((n_lab, 3, 3))
    for j in range(n):
        k = lab[j]
        q0 = points[j, 0] - centroid[k, 0]
        q1 = points[j, 1] - centroid[k, 1]
        q2 = points[j, 2] - centroid[k, 2]
        dist[j] = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        dmax[k] = max(dmax[k], dist[j])
        cov[k, 0, 0] += q0 * q0
        cov[k, 0, 1] += q0 * q1
        cov[k, 0, 2] += q0 * q2
        cov[k, 1, 1] += q1 * q1
        cov[k, 1, 2] += q1 * q2
        cov[k, 2, 2] += q2 * q2
    for k in range(n_lab):
        c = max(size[k], 1)
        for a in range(3):
            for b in range(a, 3):
                cov[k, a, b] /= c
                cov[k, b, a] = cov[k, a, b]
    for j in range(n):
        dist[j] = dist[j] / dmax[lab[j]] if dmax[lab[j]] > 0 else 0.0
    return size, centroid, dist, cov
