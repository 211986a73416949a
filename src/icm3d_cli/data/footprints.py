"""2D footprints (convex polygons on the floor plane) for placing objects without interpenetration.

Objects stand in the vertical prism over their footprint, so two objects whose footprints do not
overlap cannot interpenetrate. Overlap is tested with the separating-axis theorem; a tolerance
``eps`` lets footprints *touch* (share an edge) without counting as overlapping, which is how
neighbours are pushed into contact (:func:`slide_to_contact`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def rectangle(half_x: float, half_y: float, yaw: float = 0.0, centre: Sequence[float] = (0, 0)) -> np.ndarray:
    """Corners ``(4, 2)`` of a rectangle of half sizes ``half_x, half_y`` rotated by ``yaw``."""
    local = np.array([[-half_x, -half_y], [half_x, -half_y], [half_x, half_y], [-half_x, half_y]])
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(centre, dtype=np.float64)


def circle(radius: float, centre: Sequence[float] = (0, 0), sides: int = 16) -> np.ndarray:
    """A regular polygon circumscribing a circle of ``radius`` (so the round object lies inside)."""
    theta = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    r = radius / np.cos(np.pi / sides)
    return np.stack([np.cos(theta), np.sin(theta)], 1) * r + np.asarray(centre, dtype=np.float64)


def _axes(poly: np.ndarray) -> np.ndarray:
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], 1)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def overlap(a: np.ndarray, b: np.ndarray, eps: float = 1e-3) -> bool:
    """True when convex polygons ``a`` and ``b`` overlap by more than ``eps`` along every axis."""
    for axis in np.concatenate([_axes(a), _axes(b)]):
        pa, pb = a @ axis, b @ axis
        if pa.max() <= pb.min() + eps or pb.max() <= pa.min() + eps:
            return False
    return True


def overlaps_any(poly: np.ndarray, others: Sequence[np.ndarray], eps: float = 1e-3) -> bool:
    return any(overlap(poly, o, eps) for o in others)


def inside(poly: np.ndarray, lo: Sequence[float], hi: Sequence[float], tol: float = 1e-6) -> bool:
    """True when every corner of ``poly`` lies in the axis-aligned box ``[lo, hi]``."""
    return bool(np.all(poly >= np.asarray(lo) - tol) and np.all(poly <= np.asarray(hi) + tol))


def contains(outer: np.ndarray, inner: np.ndarray, margin: float = 0.0) -> bool:
    """True when every corner of convex ``inner`` lies inside convex ``outer`` (counter-clockwise),
    at least ``margin`` from its edges."""
    edges = np.roll(outer, -1, axis=0) - outer
    rel = inner[:, None, :] - outer[None, :, :]  # (Ni, No, 2)
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return bool(np.all(cross / np.linalg.norm(edges, axis=1)[None, :] >= margin))


def slide_to_contact(
    poly: np.ndarray, direction: np.ndarray, obstacle: np.ndarray, max_distance: float, steps: int = 20
) -> float | None:
    """How far ``poly`` can move along unit ``direction`` until it touches ``obstacle``.

    ``poly`` must start clear of ``obstacle``; returns None when it never reaches it within
    ``max_distance``. Bisection: the result is within ``max_distance / 2**steps`` of contact.
    """
    d = np.asarray(direction, dtype=np.float64)
    if overlap(poly, obstacle) or not overlap(poly + d * max_distance, obstacle):
        return None
    lo, hi = 0.0, max_distance
    for _ in range(steps):
        mid = (lo + hi) / 2
        if overlap(poly + d * mid, obstacle):
            hi = mid
        else:
            lo = mid
    return lo
