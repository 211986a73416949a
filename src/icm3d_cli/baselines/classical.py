"""The classical baseline: RANSAC plane removal, then DBSCAN on what is left (no learning).

What a point-cloud user tries first with Open3D: thin the scan to one point per ``voxel_size``,
take away the large planes (floor, walls, ceiling; each plane found by RANSAC must hold at
least ``plane_min_fraction`` of the thinned points), cluster the rest with DBSCAN (``eps``,
``min_points``) and call each cluster of at least ``min_instance_points`` voxels an object.
Plane points, DBSCAN noise and small clusters get no instance. There is no confidence, so a
cluster's score is its size relative to the largest (bigger clusters rank first). RANSAC is
seeded (``seed``), so a run is repeatable. No classes: semantic is -1 everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClassicalSettings:
    voxel_size: float = 0.02
    plane_distance: float = 0.03
    plane_min_fraction: float = 0.05
    max_planes: int = 8
    ransac_iterations: int = 1000
    eps: float = 0.05
    min_points: int = 10
    min_instance_points: int = 50
    seed: int = 0


def remove_planes(xyz: np.ndarray, settings: ClassicalSettings) -> np.ndarray:
    """Boolean mask (N,) of the points on the large planes RANSAC finds one after another."""
    from icm3d_cli.open3d_import import import_open3d

    o3d = import_open3d()
    o3d.utility.random.seed(settings.seed)
    on_plane = np.zeros(len(xyz), dtype=bool)
    need = max(int(settings.plane_min_fraction * len(xyz)), 3)
    for _ in range(settings.max_planes):
        rest = np.flatnonzero(~on_plane)
        if len(rest) < need:
            break
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[rest].astype(np.float64)))
        _, inliers = cloud.segment_plane(settings.plane_distance, 3, settings.ransac_iterations)
        if len(inliers) < need:
            break
        on_plane[rest[np.asarray(inliers, dtype=np.int64)]] = True
    return on_plane


def dbscan(xyz: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """Open3D's DBSCAN labels (N,): 0.. per cluster, -1 noise."""
    from icm3d_cli.open3d_import import import_open3d

    o3d = import_open3d()

    if len(xyz) == 0:
        return np.zeros(0, np.int64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    return np.asarray(cloud.cluster_dbscan(eps, min_points, print_progress=False), dtype=np.int64)


@dataclass(frozen=True)
class PlanesRemoved:
    """A scan thinned and stripped of its planes: what DBSCAN then clusters (so a parameter sweep
    over ``eps`` / ``min_points`` runs RANSAC once). ``points``: the finite input points;
    ``owner[i]``: the voxel of ``points[i]``; ``thin``: one point per voxel; ``on_plane`` per voxel."""

    size: int
    points: np.ndarray
    owner: np.ndarray
    thin: np.ndarray
    on_plane: np.ndarray


def prepare(xyz: np.ndarray, settings: ClassicalSettings = ClassicalSettings()) -> PlanesRemoved:
    from icm3d_cli.pipeline.segment import voxel_thin

    xyz = np.asarray(xyz, dtype=np.float64)
    points = np.flatnonzero(np.isfinite(xyz).all(axis=1))
    keep, owner = voxel_thin(xyz[points], settings.voxel_size)
    thin = xyz[points][keep]
    return PlanesRemoved(len(xyz), points, owner, thin, remove_planes(thin, settings) if len(thin) else np.zeros(0, bool))


def cluster(prep: PlanesRemoved, settings: ClassicalSettings = ClassicalSettings()) -> tuple[np.ndarray, np.ndarray]:
    """``(instance (N,) int32, 1..K or 0; score (N,) float32)`` for every input point."""
    instance = np.zeros(prep.size, np.int32)
    score = np.zeros(prep.size, np.float32)
    if len(prep.thin) == 0:
        return instance, score
    rest = np.flatnonzero(~prep.on_plane)
    labels = np.full(len(prep.thin), -1, np.int64)
    labels[rest] = dbscan(prep.thin[rest], settings.eps, settings.min_points)
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    big = counts >= settings.min_instance_points
    ids, counts = ids[big], counts[big]
    order = np.argsort(-counts, kind="stable")  # instance 1 = the largest cluster
    thin_inst = np.zeros(len(prep.thin), np.int32)
    thin_score = np.zeros(len(prep.thin), np.float32)
    for rank, j in enumerate(order, start=1):
        members = labels == ids[j]
        thin_inst[members] = rank
        thin_score[members] = counts[j] / counts[order[0]]
    instance[prep.points] = thin_inst[prep.owner]
    score[prep.points] = thin_score[prep.owner]
    return instance, score


def segment_classical(xyz: np.ndarray, settings: ClassicalSettings = ClassicalSettings()) -> tuple[np.ndarray, np.ndarray]:
    """``(instance (N,) int32, 1..K or 0; score (N,) float32)`` for every point of ``xyz (N, 3)``."""
    return cluster(prepare(xyz, settings), settings)
