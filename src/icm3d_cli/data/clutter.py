"""Unlabelled clutter for synthetic rooms: things a real room holds that no class list names.

ScanNet's scans are a fifth unlabelled for its 20 classes (``bench/unlabelled_classes.py`` on the
17 scans in ``../shared/data``: 8 % of the points unannotated, 4 % "otherprop", then blinds,
other structure, ceiling, television, pillow, night stand, shelves, lamp ...), and much of it
lies against walls and furniture. The generator's own
rooms label every object, so a model trained on them has never seen an object it should keep
apart from its neighbours without knowing its class. This module adds such objects:

- ``pile``: a lumpy, flattened blob on the floor (clothes, a bag, a heap), against a wall or a
  piece of furniture or free;
- ``stack``: one to three boxes stacked on the floor, against a wall or furniture;
- ``panel``: a board on a wall (a television, a whiteboard, a mirror, a shelf), 2-8 cm deep;
- ``top``: a box or a blob standing on a free support of a piece of furniture (a monitor, a bag).

Each is one instance whose class is ``None``: its points get semantic -1 (ignored, as ScanNet's
non-benchmark objects are), so a model learns to separate it from its neighbours without
learning a class for it. Placement uses the room's :class:`~icm3d_cli.data.scene.Placer`, so
nothing interpenetrates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from icm3d_cli.data import footprints as fp
from icm3d_cli.data.furniture import Part
from icm3d_cli.data.meshes import Mesh, box, lathe, merge
from icm3d_cli.data.scene import Placed, Placer, SceneObject, footprint, place

if TYPE_CHECKING:
    from icm3d_cli.data.rooms import Room

KINDS = ("pile", "stack", "panel", "top")
KIND_WEIGHTS = (0.4, 0.25, 0.2, 0.15)
PALETTES = ("fabric", "cardboard", "bright", "metal", "appliance")


def blob_mesh(rng: np.random.Generator, radius: float, height: float, segments: int = 20, rings: int = 10) -> Mesh:
    """A closed lumpy blob standing on ``z = 0``, about ``2 radius`` across and ``height`` high:
    a sphere whose radius varies smoothly with direction (two random low-order waves), squashed
    to ``height`` and cut flat at the bottom."""
    phi = np.linspace(0.0, np.pi, rings + 1)
    mesh = lathe(np.sin(phi), -np.cos(phi), segments)  # unit sphere, south pole first
    v = mesh.vertices.copy()
    theta = np.arctan2(v[:, 1], v[:, 0])
    lump = np.ones(len(v))
    for _ in range(2):
        k, m = int(rng.integers(1, 4)), int(rng.integers(1, 3))
        lump += rng.uniform(0.08, 0.2) * np.sin(k * theta + rng.uniform(0, 2 * np.pi)) * np.cos(m * np.arccos(np.clip(-v[:, 2], -1, 1)))
    v *= lump[:, None]
    v[:, 2] = np.maximum(v[:, 2], -0.6)  # a flat base
    lo, hi = v.min(axis=0), v.max(axis=0)
    scale = np.array([2 * radius / (hi[0] - lo[0]), 2 * radius / (hi[1] - lo[1]), height / (hi[2] - lo[2])])
    v = (v - (lo + hi) / 2 * np.array([1, 1, 0]) - np.array([0, 0, lo[2]])) * scale
    return Mesh(v, mesh.triangles)


def pile(rng: np.random.Generator) -> Part:
    r = float(rng.uniform(0.12, 0.35))
    h = float(rng.uniform(0.08, min(0.45, 1.6 * r)))
    sx = float(rng.uniform(0.6, 1.0))
    mesh = blob_mesh(rng, r, h)
    mesh = Mesh(mesh.vertices * np.array([1.0, sx, 1.0]), mesh.triangles)
    return Part("clutter", mesh, (r, r * sx), h)


def stack(rng: np.random.Generator) -> Part:
    parts, z = [], 0.0
    hx, hy = float(rng.uniform(0.12, 0.3)), float(rng.uniform(0.1, 0.25))
    for _ in range(int(rng.integers(1, 4))):
        h = float(rng.uniform(0.1, 0.35))
        parts.append(box((2 * hx, 2 * hy, h), (float(rng.uniform(-0.2, 0.2)) * hx, float(rng.uniform(-0.2, 0.2)) * hy, z + h / 2)))
        z += h
        hx, hy = hx * float(rng.uniform(0.7, 1.0)), hy * float(rng.uniform(0.7, 1.0))
    lo, hi = merge(parts).bounds
    return Part("clutter", merge(parts), (float(max(-lo[0], hi[0])), float(max(-lo[1], hi[1]))), z)


FLOOR_KINDS: dict[str, Callable[[np.random.Generator], Part]] = {"pile": pile, "stack": stack}


def top_item(rng: np.random.Generator, clearance: float, half: float) -> Part | None:
    """A monitor-like box or a blob for a support ``clearance`` high and ``2 half`` wide."""
    if rng.random() < 0.5:
        hx, hy, h = min(float(rng.uniform(0.15, 0.4)), half), min(float(rng.uniform(0.03, 0.12)), half), min(float(rng.uniform(0.2, 0.5)), clearance - 0.01)
        part = Part("clutter", box((2 * hx, 2 * hy, h), (0, 0, h / 2)), (hx, hy), h)
    else:
        r = min(float(rng.uniform(0.08, 0.25)), half)
        h = min(float(rng.uniform(0.05, 0.25)), clearance - 0.01)
        part = Part("clutter", blob_mesh(rng, r, h), (r, r), h)
    return part if part.height >= 0.03 and min(part.half) >= 0.02 else None


def place_clutter(
    rng: np.random.Generator,
    room: Room,
    placer: Placer,
    keep_out: list[tuple[np.ndarray, float]],
    furniture: list[Placed],
    count: int,
    colour: Callable[[str], np.ndarray],
    wall_slot: Callable[[np.random.Generator, Part], tuple[float, tuple[float, float]]],
    touch_slot: Callable[[np.random.Generator, Placed, Part], tuple[float, tuple[float, float]] | None],
    wall_panel: Callable[[np.random.Generator], tuple[np.ndarray, float, float, Mesh] | None],
) -> list[SceneObject]:
    """Up to ``count`` clutter objects (class None) for ``room``; the room module passes its
    placement helpers (a pose against a wall, a pose touching a placed piece, a free stretch of
    wall for a panel) so the clutter follows the furniture's rules."""
    out: list[SceneObject] = []
    hosts = [(p, s) for p in furniture if p.part is not None for s in p.part.supports if s.clearance >= 0.1]
    p = np.asarray(KIND_WEIGHTS) / sum(KIND_WEIGHTS)
    for _ in range(count):
        kind = KINDS[int(rng.choice(len(KINDS), p=p))]
        hue = colour(PALETTES[int(rng.integers(len(PALETTES)))])
        if kind == "panel":
            slot = wall_panel(rng)
            if slot is not None:
                poly, z0, z1, mesh = slot
                if placer.free(poly, z0, z1):
                    placer.add(Placed(poly, z0, z1))
                    out.append(SceneObject(None, mesh, hue))
            continue
        if kind == "top":
            if not hosts:
                continue
            host, sup = hosts[int(rng.integers(len(hosts)))]
            item = top_item(rng, sup.clearance, min(sup.half))
            if item is None:
                continue
            c, s = np.cos(host.yaw), np.sin(host.yaw)
            centre = np.asarray(host.centre) + np.array([c * sup.centre[0] - s * sup.centre[1], s * sup.centre[0] + c * sup.centre[1]])
            area = fp.rectangle(sup.half[0], sup.half[1], host.yaw, centre)
            for _ in range(10):
                pos = centre + rng.uniform(-1, 1, 2) * np.asarray(sup.half)
                yaw = float(host.yaw + rng.normal(0, 0.3))
                poly = footprint(item, yaw, (pos[0], pos[1]))
                if fp.contains(area, poly, 0.005) and placer.free(poly, sup.z, sup.z + item.height):
                    placer.add(Placed(poly, sup.z, sup.z + item.height))
                    out.append(SceneObject(None, place(item, yaw, (pos[0], pos[1]), sup.z), hue))
                    break
            continue
        part = FLOOR_KINDS[kind](rng)
        for _ in range(15):
            r = rng.random()
            if r < 0.5:
                pose = wall_slot(rng, part)
            elif furniture and r < 0.85:
                pose = touch_slot(rng, furniture[int(rng.integers(len(furniture)))], part)
            else:
                pose = (float(rng.uniform(-np.pi, np.pi)), (float(rng.uniform(0, room.width)), float(rng.uniform(0, room.depth))))
            if pose is None:
                continue
            yaw, centre = pose
            poly = footprint(part, yaw, centre)
            if not fp.inside(poly, (0.0, 0.0), (room.width, room.depth)) or not placer.free(poly, 0.0, part.height):
                continue
            if any(part.height > min_h and fp.overlap(poly, k) for k, min_h in keep_out):
                continue
            placer.add(Placed(poly, 0.0, part.height, part, yaw, centre))
            out.append(SceneObject(None, place(part, yaw, centre), hue))
            break
    return out
