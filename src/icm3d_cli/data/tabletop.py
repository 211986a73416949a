"""Tabletop clutter: a table (or just the floor) with household-sized objects (boxes, cylinders,
bowls, bottles), some touching, some stacked on boxes, seen by one or two depth cameras.

World frame: metres, z up, floor at ``z = 0``; the workspace is centred on ``x = y = 0``. The
table and the floor are one object (instance) each.
"""

from __future__ import annotations

import numpy as np

from icm3d_cli.data import footprints as fp
from icm3d_cli.data import furniture as fu
from icm3d_cli.data.classes import TABLETOP_CLASSES
from icm3d_cli.data.meshes import box, box_between, cylinder
from icm3d_cli.data.scene import Placed, Placer, SceneObject, SyntheticScene, Viewpoint, footprint, jitter_colour, place

OBJECT_COLOURS = [(200, 40, 40), (40, 120, 200), (230, 190, 40), (60, 170, 80), (240, 240, 240), (30, 30, 30), (200, 100, 160), (180, 140, 95), (250, 140, 30)]


def household_object(rng: np.random.Generator) -> fu.Part:
    kind = rng.choice(["box", "cylinder", "bowl", "bottle"], p=[0.35, 0.25, 0.2, 0.2])
    if kind == "box":
        hx, hy, h = rng.uniform(0.025, 0.12), rng.uniform(0.025, 0.09), rng.uniform(0.03, 0.22)
        return fu.Part("box", box((2 * hx, 2 * hy, h), (0, 0, h / 2)), (hx, hy), h)
    if kind == "cylinder":
        r, h = rng.uniform(0.025, 0.06), rng.uniform(0.06, 0.2)
        return fu.Part("cylinder", cylinder(r, h, 24), (r, r), h, round=True)
    if kind == "bowl":
        r, h = rng.uniform(0.06, 0.12), rng.uniform(0.04, 0.08)
        return fu.Part("bowl", fu.bowl_mesh(r, h), (r, r), h, round=True)
    r, h = rng.uniform(0.025, 0.045), rng.uniform(0.15, 0.3)
    return fu.Part("bottle", fu.bottle_mesh(r, h), (r, r), h, round=True)


def _stack_on(rng: np.random.Generator, placer: Placer, part: fu.Part) -> tuple[float, tuple[float, float], float] | None:
    """A pose on top of an already placed box (which then supports it), or None."""
    boxes = [p for p in placer.placed if p.part is not None and p.part.cls == "box"]
    if not boxes:
        return None
    base = boxes[int(rng.integers(len(boxes)))]
    yaw = base.yaw + rng.uniform(-0.3, 0.3)
    pos = np.asarray(base.centre) + rng.normal(0, 0.02, 2)
    poly = footprint(part, yaw, (pos[0], pos[1]))
    if not fp.contains(base.poly, poly, 0.0) or not placer.free(poly, base.z1, base.z1 + part.height):
        return None
    return float(yaw), (float(pos[0]), float(pos[1])), base.z1


def tabletop_scene(
    rng: np.random.Generator,
    num_objects: tuple[int, int] = (5, 25),
    floor_probability: float = 0.2,
    num_views: tuple[int, int] = (1, 2),
) -> SyntheticScene:
    """A random tabletop (see the module docstring)."""
    objects = [SceneObject("floor", box_between((-3, -3, -0.05), (3, 3, 0)), jitter_colour(rng, [(120, 120, 118), (150, 110, 75)]))]
    on_floor = rng.random() < floor_probability
    half = np.array([rng.uniform(0.3, 0.5), rng.uniform(0.25, 0.4)])
    z = 0.0
    if not on_floor:
        top = half + rng.uniform(0.05, 0.3, 2)
        z = float(rng.uniform(0.7, 0.78))
        table = fu.Part("table", fu.merge([box((2 * top[0], 2 * top[1], 0.04), (0, 0, z - 0.02)), *fu._legs(top[0], top[1], z - 0.04, 0.05, 0.03)]), (top[0], top[1]), z)
        objects.append(SceneObject("table", table.mesh, jitter_colour(rng, [(160, 115, 70), (220, 220, 218), (80, 60, 45)])))
    area = fp.rectangle(half[0], half[1])
    placer = Placer()
    wanted = int(rng.integers(num_objects[0], num_objects[1] + 1))
    tries = 0
    while sum(p.part is not None for p in placer.placed) < wanted and tries < wanted * 25:
        tries += 1
        part = household_object(rng)
        pose = _stack_on(rng, placer, part) if rng.random() < 0.2 else None
        if pose is None:
            yaw = float(rng.uniform(-np.pi, np.pi))
            pos = rng.uniform(-half, half)
            poly = footprint(part, yaw, (pos[0], pos[1]))
            if placer.placed and rng.random() < 0.6:  # slide it against a neighbour
                other = placer.placed[int(rng.integers(len(placer.placed)))]
                direction = np.asarray(other.centre) - pos
                norm = float(np.linalg.norm(direction))
                if norm > 1e-6 and placer.free(poly, 0.0, part.height):
                    d = fp.slide_to_contact(poly, direction / norm, other.poly, norm + 0.3)
                    if d is not None:
                        pos = pos + direction / norm * d
                        poly = footprint(part, yaw, (pos[0], pos[1]))
            if not fp.contains(area, poly) or not placer.free(poly, 0.0, part.height):
                continue
            pose = (yaw, (float(pos[0]), float(pos[1])), 0.0)
        yaw, centre, z0 = pose
        placer.add(Placed(footprint(part, yaw, centre), z0, z0 + part.height, part, yaw, centre))
    for p in placer.placed:
        assert p.part is not None
        objects.append(SceneObject(p.part.cls, place(p.part, p.yaw, p.centre, z + p.z0), jitter_colour(rng, OBJECT_COLOURS, 12.0)))
    views = []
    for _ in range(int(rng.integers(num_views[0], num_views[1] + 1))):
        dist, elev, azim = rng.uniform(0.6, 1.2), rng.uniform(np.radians(35), np.radians(75)), rng.uniform(-np.pi, np.pi)
        target = np.array([*rng.normal(0, 0.05, 2), z])
        eye = target + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
        views.append(Viewpoint(tuple(map(float, eye)), tuple(map(float, target))))
    return SyntheticScene("tabletop", TABLETOP_CLASSES, objects, views)
