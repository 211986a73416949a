"""Indoor rooms: a box-shaped room with floor, four walls (doors and windows cut as openings),
optional ceiling, pictures on the walls, furniture on the floor and small objects on its surfaces.

World frame: metres, z up, floor at ``z = 0``, the room's interior is ``[0, W] x [0, D]``.
Walls are numbered 0 (y = 0), 1 (x = W), 2 (y = D), 3 (x = 0); a wall position is ``s`` along it
and ``n`` outwards from its interior face. Every wall, the floor and the ceiling is one object
(one instance), whatever the openings cut it into.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icm3d_cli.data import footprints as fp
from icm3d_cli.data import furniture as fu
from icm3d_cli.data.classes import INDOOR_CLASSES
from icm3d_cli.data.clutter import place_clutter
from icm3d_cli.data.meshes import Mesh, box, box_between, merge
from icm3d_cli.data.scene import Placed, Placer, SceneObject, SyntheticScene, Viewpoint, footprint, jitter_colour, place

WALL_T = 0.12

PALETTES: dict[str, list[tuple[int, int, int]]] = {
    "wall": [(225, 222, 212), (210, 205, 190), (200, 210, 215), (230, 225, 235)],
    "floor": [(150, 110, 75), (120, 120, 118), (175, 150, 120), (95, 85, 80)],
    "ceiling": [(235, 235, 232)],
    "door": [(135, 95, 60), (220, 220, 215), (110, 80, 55)],
    "window": [(235, 235, 235), (90, 90, 95)],
    "wood": [(160, 115, 70), (120, 85, 55), (190, 160, 120), (80, 60, 45), (220, 220, 218)],
    "fabric": [(90, 100, 140), (140, 60, 60), (80, 120, 80), (170, 160, 140), (60, 60, 65)],
    "metal": [(60, 60, 65), (180, 180, 185), (40, 40, 40)],
    "cardboard": [(180, 140, 95), (200, 170, 120)],
    "bright": [(200, 40, 40), (40, 120, 200), (230, 190, 40), (60, 170, 80), (240, 240, 240), (30, 30, 30), (200, 100, 160)],
    "picture": [(170, 60, 50), (50, 90, 150), (200, 180, 90), (40, 40, 40)],
}
PALETTES["ceramic"] = [(240, 240, 238), (225, 228, 230)]
PALETTES["appliance"] = [(235, 235, 235), (170, 172, 175), (50, 50, 52)]
PALETTES["curtain"] = [(200, 180, 150), (120, 30, 40), (60, 80, 120), (230, 230, 220)]
MATERIAL = {
    "table": "wood", "desk": "wood", "chair": "wood", "sofa": "fabric", "bed": "fabric",
    "cabinet": "wood", "bookshelf": "wood", "box": "cardboard", "bin": "metal", "lamp": "metal",
    "object": "bright", "counter": "wood", "refrigerator": "appliance", "toilet": "ceramic",
    "sink": "ceramic", "bathtub": "ceramic",
}


class RoomColours:
    """The colours of one room's objects, by palette name (``PALETTES``).

    Each object gets a colour of its palette, jittered on its own, so that two chairs of one
    room differ slightly. With probability ``matched`` per palette (drawn once per room, when the
    palette is first used) the room has a matched set instead: one jittered colour for that
    palette, and every later object of it that colour with a little noise (sd 4, as the walls).
    Real rooms often look like that (a table and its chairs in one wood, identical chairs in a
    row), so colour alone cannot tell those objects apart. ``matched = 0`` draws exactly what
    per-object colours always drew, so existing datasets are unchanged.
    """

    def __init__(self, rng: np.random.Generator, matched: float = 0.0) -> None:
        if not 0.0 <= matched <= 1.0:
            raise ValueError(f"matched_colours must be in [0, 1], got {matched}")
        self.rng = rng
        self.matched = matched
        self.sets: dict[str, np.ndarray | None] = {}

    def __call__(self, key: str) -> np.ndarray:
        if self.matched == 0.0:
            return jitter_colour(self.rng, PALETTES[key])
        if key not in self.sets:
            matched = bool(self.rng.random() < self.matched)
            colour = jitter_colour(self.rng, PALETTES[key])
            self.sets[key] = colour if matched else None
            return colour
        shared = self.sets[key]
        if shared is None:
            return jitter_colour(self.rng, PALETTES[key])
        return np.clip(shared + self.rng.normal(0.0, 4.0, 3), 10, 245)


@dataclass(frozen=True)
class Theme:
    """A kind of room: how likely it is, what it must hold, the relative frequency of the rest."""

    probability: float
    required: tuple[str, ...]
    weights: dict[str, float]
    size: tuple[float, float] | None = None  # overrides the room size range


THEMES: dict[str, Theme] = {
    "office": Theme(0.25, ("desk",), {"desk": 2, "chair": 3, "cabinet": 1.5, "bookshelf": 1, "table": 0.5, "box": 1, "bin": 1, "lamp": 0.3, "sofa": 0.2}),
    "living": Theme(0.25, ("sofa",), {"sofa": 1, "table": 1, "chair": 1, "cabinet": 1, "bookshelf": 1, "lamp": 0.7, "box": 0.5, "bin": 0.3, "desk": 0.2}),
    "bedroom": Theme(0.2, ("bed",), {"cabinet": 1.5, "desk": 0.5, "chair": 0.7, "lamp": 0.5, "box": 0.7, "bin": 0.3, "bookshelf": 0.5, "table": 0.3}),
    "kitchen": Theme(0.15, ("counter",), {"counter": 1, "refrigerator": 0.6, "table": 1, "chair": 2, "cabinet": 1, "bin": 0.5, "box": 0.3}),
    "bathroom": Theme(0.15, ("toilet", "sink"), {"bathtub": 0.7, "sink": 0.3, "cabinet": 0.5, "bin": 0.5, "box": 0.2}, (2.0, 3.5)),
}


@dataclass(frozen=True)
class Opening:
    wall: int
    s0: float
    s1: float
    z0: float
    z1: float
    kind: str  # "door" or "window"


class Room:
    def __init__(self, width: float, depth: float, height: float) -> None:
        self.width, self.depth, self.height = width, depth, height

    def length(self, wall: int) -> float:
        return self.width if wall in (0, 2) else self.depth

    def point(self, wall: int, s: float, n: float) -> np.ndarray:
        w, d = self.width, self.depth
        return np.array([(s, -n), (w + n, s), (s, d + n), (-n, s)][wall], dtype=np.float64)

    @staticmethod
    def along(wall: int) -> np.ndarray:
        return np.array([(1, 0), (0, 1), (1, 0), (0, 1)][wall], dtype=np.float64)

    @staticmethod
    def inward(wall: int) -> np.ndarray:
        return np.array([(0, 1), (-1, 0), (0, -1), (1, 0)][wall], dtype=np.float64)

    @staticmethod
    def back_yaw(wall: int) -> float:
        """Yaw that turns a part's back (+y) towards ``wall``."""
        return (np.pi, -np.pi / 2, 0.0, np.pi / 2)[wall]

    def wall_box(self, wall: int, s0: float, s1: float, n0: float, n1: float, z0: float, z1: float) -> Mesh:
        a, b = self.point(wall, s0, n0), self.point(wall, s1, n1)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        return box_between((lo[0], lo[1], z0), (hi[0], hi[1], z1))


def plan_openings(rng: np.random.Generator, room: Room) -> list[Opening]:
    out: list[Opening] = []
    wanted = ["door"] * int(rng.integers(1, 3)) + ["window"] * int(rng.integers(0, 4))
    for kind in wanted:
        for _ in range(20):
            wall = int(rng.integers(4))
            length = room.length(wall)
            width = rng.uniform(0.8, 1.0) if kind == "door" else rng.uniform(0.6, min(1.8, length - 0.6))
            if width > length - 0.4:
                continue
            s0 = rng.uniform(0.2, length - 0.2 - width)
            if kind == "door":
                z0, z1 = 0.0, min(rng.uniform(2.0, 2.15), room.height - 0.15)
            else:
                z0 = rng.uniform(0.75, 1.0)
                z1 = min(z0 + rng.uniform(1.0, 1.5), room.height - 0.2)
            new = Opening(wall, s0, s0 + width, z0, z1, kind)
            if not all(o.wall != wall or s0 > o.s1 + 0.3 or s0 + width < o.s0 - 0.3 for o in out):
                continue
            if kind == "door" and any(o.kind == "door" and fp.overlap(swing_area(room, o), swing_area(room, new)) for o in out):
                continue  # two doors that would swing into each other
            out.append(new)
            break
    return out


def swing_area(room: Room, o: Opening) -> np.ndarray:
    """The floor in front of a door that its leaf may sweep (kept free of furniture)."""
    width = o.s1 - o.s0
    along, inward = room.along(o.wall), room.inward(o.wall)
    centre = room.point(o.wall, (o.s0 + o.s1) / 2, 0.0) + inward * (width + 0.15) / 2
    return fp.rectangle(width / 2 + 0.05, (width + 0.15) / 2, float(np.arctan2(along[1], along[0])), centre)


def wall_mesh(room: Room, wall: int, openings: list[Opening]) -> Mesh:
    """The wall cut into full-height pieces between openings and pieces below/above each opening."""
    lo, hi = (-WALL_T, room.length(wall) + WALL_T) if wall in (0, 2) else (0.0, room.length(wall))
    holes = sorted((o for o in openings if o.wall == wall), key=lambda o: o.s0)
    pieces, s = [], lo
    for o in holes:
        pieces.append(room.wall_box(wall, s, o.s0, 0, WALL_T, 0, room.height))
        if o.z0 > 0:
            pieces.append(room.wall_box(wall, o.s0, o.s1, 0, WALL_T, 0, o.z0))
        pieces.append(room.wall_box(wall, o.s0, o.s1, 0, WALL_T, o.z1, room.height))
        s = o.s1
    pieces.append(room.wall_box(wall, s, hi, 0, WALL_T, 0, room.height))
    return merge(pieces)


def door_mesh(rng: np.random.Generator, room: Room, o: Opening) -> tuple[Mesh, np.ndarray]:
    """A door leaf hinged at the opening's start, closed or swung into the room; returns the mesh
    and the footprint kept clear in front of the door (the swing area)."""
    width, t = o.s1 - o.s0 - 0.01, 0.04
    angle = 0.0 if rng.random() < 0.4 else rng.uniform(np.radians(15), np.radians(95))
    along, inward = room.along(o.wall), room.inward(o.wall)
    direction = np.cos(angle) * along + np.sin(angle) * inward
    side = np.array([-direction[1], direction[0]])
    if side @ inward < 0:
        side = -side
    hinge = room.point(o.wall, o.s0 + 0.005, 0.0)
    centre = hinge + direction * width / 2 + side * t / 2
    yaw = float(np.arctan2(direction[1], direction[0]))
    leaf = box((width, t, o.z1 - 0.01), (0, 0, 0)).placed(yaw, (centre[0], centre[1], (o.z1 - 0.01) / 2))
    return leaf, swing_area(room, o)


def window_mesh(room: Room, o: Opening) -> Mesh:
    """Frame, mullion and sill of a window; the glass is not modelled (laser light passes it)."""
    f, n0, n1 = 0.05, WALL_T * 0.4, WALL_T * 0.6
    parts = [
        room.wall_box(o.wall, o.s0, o.s1, n0, n1, o.z0, o.z0 + f),
        room.wall_box(o.wall, o.s0, o.s1, n0, n1, o.z1 - f, o.z1),
        room.wall_box(o.wall, o.s0, o.s0 + f, n0, n1, o.z0, o.z1),
        room.wall_box(o.wall, o.s1 - f, o.s1, n0, n1, o.z0, o.z1),
        room.wall_box(o.wall, o.s0 - 0.04, o.s1 + 0.04, -0.05, 0.0, o.z0 - 0.03, o.z0),  # sill, on the wall face
    ]
    if o.s1 - o.s0 > 1.0:
        mid = (o.s0 + o.s1) / 2
        parts.append(room.wall_box(o.wall, mid - f / 2, mid + f / 2, n0, n1, o.z0, o.z1))
    return merge(parts)


def curtain_mesh(rng: np.random.Generator, room: Room, o: Opening) -> tuple[Mesh, np.ndarray, float]:
    """A wavy sheet hanging in front of a window, to the floor or to below the sill; returns the
    mesh, its footprint and its top."""
    s0, s1 = max(o.s0 - 0.15, 0.05), min(o.s1 + 0.15, room.length(o.wall) - 0.05)
    top = min(room.height - 0.03, o.z1 + 0.12)
    bottom = 0.02 if rng.random() < 0.7 else max(o.z0 - 0.1, 0.02)
    wave, phase = rng.uniform(0.1, 0.2), rng.uniform(0, 2 * np.pi)
    s = np.linspace(s0, s1, int(np.ceil((s1 - s0) / 0.02)) + 1)
    n = -0.095 - 0.025 * np.sin(2 * np.pi * s / wave + phase)  # clear of the window sill (5 cm)
    xy = np.stack([room.point(o.wall, a, b) for a, b in zip(s, n)])
    verts = np.concatenate([np.c_[xy, np.full(len(s), bottom)], np.c_[xy, np.full(len(s), top)]])
    i = np.arange(len(s) - 1)
    k = len(s)
    tris = np.concatenate([np.stack([i, i + 1, i + k], 1), np.stack([i + 1, i + k + 1, i + k], 1)]).astype(np.int32)
    a, b = room.point(o.wall, s0, -0.125), room.point(o.wall, s1, -0.065)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    poly = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return Mesh(verts, tris), poly, top


def _in_room(room: Room, poly: np.ndarray) -> bool:
    return fp.inside(poly, (0.0, 0.0), (room.width, room.depth))


def _try_wall(rng: np.random.Generator, room: Room, part: fu.Part) -> tuple[float, tuple[float, float]]:
    wall = int(rng.integers(4))
    length = room.length(wall)
    hx, hy = part.half
    s = rng.uniform(hx, max(hx, length - hx))
    c = room.point(wall, s, 0.0) + room.inward(wall) * (hy + rng.uniform(0.0, 0.02))
    return room.back_yaw(wall), (float(c[0]), float(c[1]))


def _try_free(rng: np.random.Generator, room: Room, part: fu.Part) -> tuple[float, tuple[float, float]]:
    yaw = rng.integers(4) * np.pi / 2 + (rng.normal(0, 0.05) if rng.random() < 0.6 else rng.uniform(-np.pi, np.pi))
    return float(yaw), (float(rng.uniform(0, room.width)), float(rng.uniform(0, room.depth)))


def _try_touch(rng: np.random.Generator, anchor: Placed, part: fu.Part, face: bool) -> tuple[float, tuple[float, float]] | None:
    """Put ``part`` flush against a side of ``anchor`` (``face``: its front turned to the anchor)."""
    assert anchor.part is not None
    k = int(rng.integers(4))
    normal_local = [(0, -1), (1, 0), (0, 1), (-1, 0)][k]
    c, s = np.cos(anchor.yaw), np.sin(anchor.yaw)
    normal = np.array([c * normal_local[0] - s * normal_local[1], s * normal_local[0] + c * normal_local[1]])
    if face:  # front (-y local) towards the anchor: local -y = -normal
        yaw = float(np.arctan2(-normal[0], normal[1]))
    else:
        yaw = anchor.yaw + rng.integers(4) * np.pi / 2
    reach = max(anchor.part.half) + max(part.half) + 0.3
    lateral = np.array([-normal[1], normal[0]]) * rng.uniform(-0.8, 0.8) * (anchor.part.half[0] if k % 2 == 0 else anchor.part.half[1])
    start = np.asarray(anchor.centre) + normal * reach + lateral
    poly = footprint(part, yaw, (start[0], start[1]))
    dist = fp.slide_to_contact(poly, -normal, anchor.poly, reach + 0.3)
    if dist is None:
        return None
    end = start - normal * dist
    return yaw, (float(end[0]), float(end[1]))


def place_furniture(rng: np.random.Generator, room: Room, placer: Placer, keep_out: list[tuple[np.ndarray, float]], theme: Theme, count: int) -> list[Placed]:
    names = list(theme.weights)
    weights = np.array([theme.weights[n] for n in names], dtype=np.float64)
    kinds = list(theme.required) + list(rng.choice(names, size=max(count - len(theme.required), 0), p=weights / weights.sum()))
    kinds[len(theme.required):] = sorted(kinds[len(theme.required):], key=lambda k: k == "chair")  # chairs last: pulled up to tables
    out: list[Placed] = []
    for kind in kinds:
        part = fu.FLOOR_FURNITURE[kind](rng)
        for _ in range(30):
            tables = [p for p in out if p.part is not None and p.part.cls in ("table", "desk")]
            r = rng.random()
            if kind == "chair" and tables and r < 0.7:
                pose = _try_touch(rng, tables[int(rng.integers(len(tables)))], part, face=True)
            elif r < fu.WALL_PREFERENCE[kind]:
                pose = _try_wall(rng, room, part)
            elif out and r < fu.WALL_PREFERENCE[kind] + 0.35:
                pose = _try_touch(rng, out[int(rng.integers(len(out)))], part, face=False)
            else:
                pose = _try_free(rng, room, part)
            if pose is None:
                continue
            yaw, centre = pose
            poly = footprint(part, yaw, centre)
            if not _in_room(room, poly) or not placer.free(poly, 0.0, part.height):
                continue
            if any(part.height > min_h and fp.overlap(poly, k) for k, min_h in keep_out):
                continue
            out.append(placer.add(Placed(poly, 0.0, part.height, part, yaw, centre)))
            break
    return out


def place_small_objects(rng: np.random.Generator, host: Placed) -> list[tuple[fu.Part, float, tuple[float, float], float]]:
    """Items on the supports of ``host``: (part, yaw, centre, z) in world coordinates."""
    assert host.part is not None
    out = []
    c, s = np.cos(host.yaw), np.sin(host.yaw)
    for sup in host.part.supports:
        if sup.clearance < 0.05 or rng.random() > 0.65:
            continue
        centre = np.asarray(host.centre) + np.array([c * sup.centre[0] - s * sup.centre[1], s * sup.centre[0] + c * sup.centre[1]])
        area = fp.rectangle(sup.half[0], sup.half[1], host.yaw, centre)
        local = Placer()
        for _ in range(int(rng.integers(1, 5))):
            if host.part.cls in ("table", "desk") and rng.random() < 0.12:
                item: fu.Part | None = fu.table_lamp(rng)
            else:
                item = fu.small_object(rng, sup.clearance, min(sup.half))
            if item is None or item.height > sup.clearance:
                continue
            for _ in range(15):
                yaw = float(host.yaw + rng.uniform(-np.pi, np.pi) * (rng.random() < 0.5))
                pos = centre + rng.uniform(-1, 1, 2) * np.asarray(sup.half)
                poly = footprint(item, yaw, (pos[0], pos[1]))
                if local.placed and rng.random() < 0.4:  # push it against a neighbour
                    other = local.placed[int(rng.integers(len(local.placed)))].poly
                    direction = other.mean(axis=0) - pos
                    norm = np.linalg.norm(direction)
                    if norm > 1e-6 and local.free(poly, 0.0, 1.0):
                        d = fp.slide_to_contact(poly, direction / norm, other, norm + 0.2)
                        if d is not None:
                            pos = pos + direction / norm * d
                            poly = footprint(item, yaw, (pos[0], pos[1]))
                if fp.contains(area, poly, 0.005) and local.free(poly, 0.0, 1.0):
                    local.add(Placed(poly, 0.0, 1.0))
                    out.append((item, yaw, (float(pos[0]), float(pos[1])), sup.z))
                    break
    return out


def wall_rect(rng: np.random.Generator, room: Room, openings: list[Opening], width: tuple[float, float],
              height: tuple[float, float], depth: float, centre_z: tuple[float, float]) -> tuple[np.ndarray, float, float, Mesh] | None:
    """A board ``depth`` thick on a random stretch of wall clear of openings (size and centre height
    drawn from the ranges): its footprint, bottom, top and mesh; None when the draw does not fit."""
    wall = int(rng.integers(4))
    w, h = rng.uniform(*width), rng.uniform(*height)
    length = room.length(wall)
    if w > length - 0.4:
        return None
    s0 = rng.uniform(0.2, length - 0.2 - w)
    z0 = rng.uniform(*centre_z) - h / 2
    if z0 + h > room.height - 0.1 or any(o.wall == wall and s0 < o.s1 + 0.1 and s0 + w > o.s0 - 0.1 for o in openings):
        return None
    a, b = room.point(wall, s0, -depth), room.point(wall, s0 + w, 0.0)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    poly = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return poly, float(z0), float(z0 + h), room.wall_box(wall, s0, s0 + w, -depth, 0.0, z0, z0 + h)


def _wall_items(rng: np.random.Generator, room: Room, openings: list[Opening], placer: Placer) -> list[Mesh]:
    """Pictures hung on free stretches of wall, above whatever furniture stands there."""
    out = []
    for _ in range(int(rng.integers(0, 4))):
        for _ in range(10):
            slot = wall_rect(rng, room, openings, (0.3, 1.2), (0.3, 0.9), 0.025, (1.1, 1.8))
            if slot is None:
                continue
            poly, z0, z1, mesh = slot
            if not placer.free(poly, z0, z1):
                continue
            placer.add(Placed(poly, z0, z1))
            out.append(mesh)
            break
    return out


def _scanner_positions(rng: np.random.Generator, room: Room, placer: Placer, count: int) -> list[Viewpoint]:
    out = []
    for _ in range(count):
        for attempt in range(50):
            xy = rng.uniform((0.4, 0.4), (room.width - 0.4, room.depth - 0.4))
            probe = fp.rectangle(0.15, 0.15, 0.0, xy)
            if placer.free(probe, 0.0, 2.0) or attempt == 49:
                out.append(Viewpoint((float(xy[0]), float(xy[1]), float(rng.uniform(1.2, 1.7)))))
                break
    return out


def indoor_scene(
    rng: np.random.Generator,
    room_size: tuple[float, float] = (3.0, 8.0),
    room_height: tuple[float, float] = (2.4, 3.0),
    ceiling_probability: float = 0.5,
    num_poses: tuple[int, int] = (1, 3),
    furniture_per_m2: float = 0.45,
    curtain_probability: float = 0.35,
    theme: str | None = None,
    matched_colours: float = 0.0,
    clutter: float = 0.0,
) -> SyntheticScene:
    """A random furnished room (see the module docstring for the frame and the labelling).
    ``theme`` (office, living, bedroom, kitchen, bathroom) is drawn by THEMES' probabilities
    unless given. ``matched_colours``: see :class:`RoomColours` (0, the default, gives every
    object a colour of its own). ``clutter``: unlabelled objects per m² of floor
    (:mod:`clutter`; class None, semantic -1), drawn after everything else, so 0 (the default)
    draws nothing and leaves the room as it was."""
    names = list(THEMES)
    if theme is None:
        theme = names[int(rng.choice(len(names), p=np.array([THEMES[n].probability for n in names])))]
    kind = THEMES[theme]
    size = kind.size or room_size
    room = Room(float(rng.uniform(*size)), float(rng.uniform(*size)), float(rng.uniform(*room_height)))
    w, d, h = room.width, room.depth, room.height
    colour = RoomColours(rng, matched_colours)
    objects = [SceneObject("floor", box_between((-WALL_T, -WALL_T, -0.05), (w + WALL_T, d + WALL_T, 0.0)), colour("floor"))]
    openings = plan_openings(rng, room)
    wall_colour = colour("wall")
    for wall in range(4):
        objects.append(SceneObject("wall", wall_mesh(room, wall, openings), np.clip(wall_colour + rng.normal(0, 4, 3), 0, 255)))
    if rng.random() < ceiling_probability:
        objects.append(SceneObject("ceiling", box_between((-WALL_T, -WALL_T, h), (w + WALL_T, d + WALL_T, h + 0.05)), colour("ceiling")))
    keep_out: list[tuple[np.ndarray, float]] = []
    placer = Placer()
    for o in openings:
        if o.kind == "door":
            leaf, keep = door_mesh(rng, room, o)
            objects.append(SceneObject("door", leaf, colour("door")))
            keep_out.append((keep, -1.0))
        else:
            objects.append(SceneObject("window", window_mesh(room, o), colour("window")))
            centre = room.point(o.wall, (o.s0 + o.s1) / 2, 0.0) + room.inward(o.wall) * 0.15
            along = room.along(o.wall)
            keep_out.append((fp.rectangle((o.s1 - o.s0) / 2, 0.15, float(np.arctan2(along[1], along[0])), centre), o.z0 - 0.05))
            if rng.random() < curtain_probability:
                sheet, poly, top = curtain_mesh(rng, room, o)
                objects.append(SceneObject("curtain", sheet, colour("curtain")))
                placer.add(Placed(poly, 0.0, top))
    count = max(3, int(rng.poisson(furniture_per_m2 * w * d)))
    furniture = place_furniture(rng, room, placer, keep_out, kind, count)
    on_supports: list[Placed] = []  # small objects, kept apart by their own placer per support
    for item in furniture:
        assert item.part is not None
        objects.append(SceneObject(item.part.cls, place(item.part, item.yaw, item.centre), colour(MATERIAL[item.part.cls])))
        for small, yaw, centre, z in place_small_objects(rng, item):
            objects.append(SceneObject(small.cls, place(small, yaw, centre, z), colour(MATERIAL[small.cls])))
            on_supports.append(Placed(footprint(small, yaw, centre), z, z + small.height))
    for mesh in _wall_items(rng, room, openings, placer):
        objects.append(SceneObject("picture", mesh, colour("picture")))
    if clutter > 0:
        for p in on_supports:  # so clutter put on a support keeps clear of them
            placer.add(p)
        objects += place_clutter(
            rng, room, placer, keep_out, furniture, int(rng.poisson(clutter * w * d)), colour,
            wall_slot=lambda r, part: _try_wall(r, room, part),
            touch_slot=lambda r, anchor, part: _try_touch(r, anchor, part, face=False),
            wall_panel=lambda r: wall_rect(r, room, openings, (0.4, 1.4), (0.3, 1.0), float(r.uniform(0.02, 0.08)), (0.8, 1.8)),
        )
    viewpoints = _scanner_positions(rng, room, placer, int(rng.integers(num_poses[0], num_poses[1] + 1)))
    return SyntheticScene("indoor", INDOOR_CLASSES, objects, viewpoints)
