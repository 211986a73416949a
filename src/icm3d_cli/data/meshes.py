"""Triangle meshes of simple parts (boxes, surfaces of revolution) in plain numpy.

A :class:`Mesh` is ``vertices (V, 3) float64`` and ``triangles (T, 3) int32``. Winding is not
relied on anywhere: the ray caster hits both sides and shading uses ``|n . d|``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_BOX_CORNERS = np.array(
    [[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=np.float64
)
# 12 triangles over the 8 corners above (index = x + 2 y + 4 z)
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 1], [1, 2, 3],  # z-
        [4, 5, 6], [5, 7, 6],  # z+
        [0, 1, 4], [1, 5, 4],  # y-
        [2, 6, 3], [3, 6, 7],  # y+
        [0, 4, 2], [2, 4, 6],  # x-
        [1, 3, 5], [3, 7, 5],  # x+
    ],
    dtype=np.int32,
)


@dataclass
class Mesh:
    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def translated(self, offset: Sequence[float]) -> "Mesh":
        return Mesh(self.vertices + np.asarray(offset, dtype=np.float64), self.triangles)

    def rotated_z(self, yaw: float) -> "Mesh":
        """Rotated by ``yaw`` radians about the z axis through the origin."""
        return Mesh(self.vertices @ rotation_z(yaw).T, self.triangles)

    def placed(self, yaw: float, offset: Sequence[float]) -> "Mesh":
        """Rotated about z, then translated: local frame -> world frame."""
        return self.rotated_z(yaw).translated(offset)


def rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box(size: Sequence[float], centre: Sequence[float] = (0.0, 0.0, 0.0)) -> Mesh:
    """Axis-aligned closed box of ``size`` (sx, sy, sz) around ``centre``."""
    verts = _BOX_CORNERS * np.asarray(size, dtype=np.float64) + np.asarray(centre, dtype=np.float64)
    return Mesh(verts, _BOX_TRIANGLES.copy())


def box_between(lo: Sequence[float], hi: Sequence[float]) -> Mesh:
    """Axis-aligned box spanning the corners ``lo`` and ``hi``."""
    lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return box(hi_a - lo_a, (lo_a + hi_a) / 2)


def lathe(radii: Sequence[float], heights: Sequence[float], segments: int = 24) -> Mesh:
    """Surface of revolution about the z axis of the polyline ``(radii[i], heights[i])``.

    A profile that starts and ends on the axis (radius 0) gives a closed surface; open profiles
    give open shells (bowls, bins, lamp shades).
    """
    r = np.asarray(radii, dtype=np.float64)
    z = np.asarray(heights, dtype=np.float64)
    theta = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)  # (S, 2)
    m = len(r)
    verts = np.empty((m, segments, 3))
    verts[:, :, :2] = r[:, None, None] * ring[None]
    verts[:, :, 2] = z[:, None]
    i = np.arange(m - 1)[:, None]
    j = np.arange(segments)[None, :]
    j1 = (j + 1) % segments
    a, b = i * segments + j, i * segments + j1
    c, d = (i + 1) * segments + j, (i + 1) * segments + j1
    tris = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return Mesh(verts.reshape(-1, 3), tris.astype(np.int32))


def cylinder(radius: float, height: float, segments: int = 24, z0: float = 0.0) -> Mesh:
    """Closed cylinder standing on ``z = z0``."""
    return lathe([0.0, radius, radius, 0.0], [z0, z0, z0 + height, z0 + height], segments)


def merge(meshes: Sequence[Mesh]) -> Mesh:
    """One mesh holding all the triangles of ``meshes``."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    verts = np.concatenate([m.vertices for m in meshes])
    tris = np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)])
    return Mesh(verts, tris.astype(np.int32))


def triangle_areas(mesh: Mesh) -> np.ndarray:
    v = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
