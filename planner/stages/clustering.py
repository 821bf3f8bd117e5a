"""Stage 8a: clusters of affordable points and the label, distance and orientation maps
(paper 5.8, Figure 6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.config import PlannerConfig
from planner.stages.points import AffordablePoints


@dataclass(frozen=True)
class Clusters:
    """Objects as clusters of affordable points.

    Attributes:
        labels: (H, W) int32, 0 = no cluster, 1..L.
        distance: (H, W) float32, distance of each point to its cluster centroid divided by
            the cluster's largest such distance, in [0, 1] (1 off clusters).
        axis: (L + 1, 3) unit major axis per label (row 0 unused).
        centroid: (L + 1, 3) metres per label (row 0 unused).
        size: (L + 1,) points per label (row 0: points left unclustered as noise).
    """

    labels: np.ndarray
    distance: np.ndarray
    axis: np.ndarray
    centroid: np.ndarray
    size: np.ndarray

    @property
    def count(self) -> int:
        return int(self.axis.shape[0] - 1)


def _image_components(pts: AffordablePoints, depth: np.ndarray, gap: float) -> np.ndarray:
    """Connected components of the affordable mask over 4-neighbours, cut at depth gaps."""
    from planner.stages.clustering_loops import pixel_components, pixel_nodes

    node, r0, c0 = pixel_nodes(np.ascontiguousarray(pts.pixels, dtype=np.int64))
    h, w = node.shape
    # The gap in the depth's own type, as numpy compares a float32 difference with it.
    d = np.ascontiguousarray(depth[r0 : r0 + h, c0 : c0 + w])
    return pixel_components(node, d, d.dtype.type(gap), pts.count)


def _dbscan(pts: AffordablePoints, eps: float, min_points: int) -> np.ndarray:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.points))
    return np.asarray(pcd.cluster_dbscan(eps=eps, min_points=max(1, min_points)), dtype=np.int64)


def cluster_points(pts: AffordablePoints, depth: np.ndarray, config: PlannerConfig) -> Clusters:
    """Cluster the affordable points and build the L, D and O maps."""
    h, w = pts.mask.shape
    if pts.count == 0:
        return Clusters(
            np.zeros((h, w), dtype=np.int32),
            np.ones((h, w), dtype=np.float32),
            np.zeros((1, 3)),
            np.zeros((1, 3)),
            np.zeros(1, np.int64),
        )
    if config.clustering == "dbscan":
        comp = _dbscan(pts, config.dbscan_eps, config.dbscan_min_points)
    else:
        comp = _image_components(pts, depth, config.cluster_depth_gap)
    # Relabel: noise and clusters below the minimum size become 0, the rest 1..L by size.
    valid = comp >= 0
    sizes = np.bincount(comp[valid]) if valid.any() else np.zeros(0, np.int64)
    big = np.flatnonzero(sizes >= max(1, config.cluster_min_pixels))
    big = big[np.argsort(-sizes[big], kind="stable")]
    remap = np.zeros(max(int(comp.max()) + 1, 1), dtype=np.int64)
    remap[big] = np.arange(1, big.size + 1)
    lab = np.where(valid, remap[np.maximum(comp, 0)], 0)
    n_lab = big.size + 1
    from planner.stages.clustering_loops import cluster_images, cluster_moments

    size, centroid, dn, cov = cluster_moments(
        lab, np.ascontiguousarray(pts.points, dtype=np.float64), n_lab
    )
    _, vecs = np.linalg.eigh(cov)
    axis = vecs[:, :, 2]
    labels_img, dist_img = cluster_images(
        np.ascontiguousarray(pts.pixels, dtype=np.int64), lab, dn, h, w
    )
    return Clusters(labels_img, dist_img, axis, centroid, size)
