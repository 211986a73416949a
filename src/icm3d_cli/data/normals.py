"""Surface normals as an input feature (``BlockConfig.use_normals``).

Why estimated, always: a model must see the same kind of normal in training and at inference,
and scans come with normals from many estimators or none at all; so icm3d ignores a file's own
normals and estimates them the one way described here, whatever the scan's density.

How: the scan is thinned to one point per ``NORMAL_VOXEL`` cube (the mean of its points, with
Open3D's ``voxel_down_sample``), Open3D fits a plane to the neighbours of each thinned point
within ``NORMAL_RADIUS`` (at most ``NORMAL_MAX_NN`` of them), and every scan point takes the
normal of its nearest thinned point. Thinning first makes the neighbourhood the same size in a
dense raw scan (training samples raw scans) and in the 4 cm scan ``segment`` tiles.

Orientation (a plane's normal has no sign): a near-horizontal surface (``|n_z| >= 0.5``: floors,
seats, table tops) points up; any other points horizontally towards the centre of the scan's
bounding box (walls into the room), so that the same surface gets the same sign in every scan.
Points with too few neighbours for a plane get what Open3D gives them (a unit vector); a point
whose nearest thinned point is farther than the radius still takes its normal.
"""

from __future__ import annotations

import numpy as np

NORMAL_VOXEL = 0.04  # metres
NORMAL_RADIUS = 0.1  # metres
NORMAL_MAX_NN = 30
UPWARD = 0.5  # |n_z| at or above which a surface counts as horizontal (60 degrees from vertical)


def orient_normals(normals: np.ndarray, xyz: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``normals (N, 3)`` with signs flipped per the module's rule (pure; ``xyz`` the points,
    ``centre`` the scan's bounding-box centre, both in the same frame)."""
    n = np.asarray(normals, np.float64)
    towards = np.asarray(centre, np.float64)[:2] - np.asarray(xyz, np.float64)[:, :2]
    horizontal = np.abs(n[:, 2]) >= UPWARD
    flip = np.where(horizontal, n[:, 2] < 0, np.einsum("ij,ij->i", n[:, :2], towards) < 0)
    return np.where(flip[:, None], -n, n)


def estimate_normals(xyz: np.ndarray, finite: np.ndarray | None = None) -> np.ndarray:
    """Unit normals ``(N, 3) float32`` of the points ``xyz (N, 3)`` (metres); rows where
    ``finite`` is False (non-finite points) get zeros."""
    from pykdtree.kdtree import KDTree

    from icm3d_cli.open3d_import import import_open3d

    o3d = import_open3d()
    xyz = np.asarray(xyz, np.float64)
    finite = np.isfinite(xyz).all(axis=1) if finite is None else np.asarray(finite, bool)
    out = np.zeros((len(xyz), 3), np.float32)
    pts = xyz[finite]
    if len(pts) == 0:
        return out
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    thin = cloud.voxel_down_sample(NORMAL_VOXEL)
    thin.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS, max_nn=NORMAL_MAX_NN))
    thin_xyz = np.asarray(thin.points)
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    thin_n = orient_normals(np.asarray(thin.normals), thin_xyz, centre)
    _, nearest = KDTree(thin_xyz).query(pts, k=1)
    out[finite] = thin_n[np.asarray(nearest, np.int64).reshape(-1)]
    return out


def rotate_normals(normals: np.ndarray, rotation: np.ndarray | None, flip: np.ndarray | None) -> np.ndarray:
    """The block augmentation's rotation about z (``(2, 2)``, applied as ``v @ rotation`` to the
    x, y columns) and axis flips (``(2,)`` of +-1), applied to normals as to coordinates; the
    isotropic scale leaves directions alone."""
    n = np.array(normals, np.float64)
    if rotation is not None:
        n[:, :2] = n[:, :2] @ rotation
    if flip is not None:
        n[:, :2] *= flip
    return n.astype(np.float32)
