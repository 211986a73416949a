"""Furniture and household objects built from simple parts, with randomised sizes.

Every builder returns a :class:`Part` in its local frame: footprint centred on the origin,
standing on ``z = 0``, back towards ``+y`` (the side that goes against a wall), front towards
``-y``. ``supports`` are the flat surfaces small objects may be put on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from icm3d_cli.data.meshes import Mesh, box, box_between, cylinder, lathe, merge


@dataclass(frozen=True)
class Support:
    """A horizontal rectangle (local frame) at height ``z`` with ``clearance`` metres free above it."""

    z: float
    centre: tuple[float, float]
    half: tuple[float, float]
    clearance: float


@dataclass
class Part:
    cls: str
    mesh: Mesh
    half: tuple[float, float]
    height: float
    supports: list[Support] = field(default_factory=list)
    round: bool = False  # footprint is the circle of radius half[0]


Builder = Callable[[np.random.Generator], Part]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _legs(hx: float, hy: float, h: float, t: float, inset: float) -> list[Mesh]:
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (hx - inset - t / 2), sy * (hy - inset - t / 2)
            out.append(box((t, t, h), (cx, cy, h / 2)))
    return out


def table(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.4, 0.9), _u(rng, 0.3, 0.5), _u(rng, 0.70, 0.78)
    top = _u(rng, 0.03, 0.05)
    parts = [box((2 * hx, 2 * hy, top), (0, 0, h - top / 2))]
    parts += _legs(hx, hy, h - top, _u(rng, 0.04, 0.07), _u(rng, 0.02, 0.08))
    return Part("table", merge(parts), (hx, hy), h, [Support(h, (0, 0), (hx, hy), 0.5)])


def desk(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.5, 0.8), _u(rng, 0.28, 0.4), _u(rng, 0.72, 0.76)
    top, side = 0.03, 0.025
    parts = [box((2 * hx, 2 * hy, top), (0, 0, h - top / 2))]
    parts.append(box_between((-hx, -hy + 0.02, 0), (-hx + side, hy, h - top)))
    if rng.random() < 0.5:  # drawer unit on the right
        parts.append(box_between((hx - 0.42, -hy + 0.04, 0), (hx, hy, h - top)))
    else:
        parts.append(box_between((hx - side, -hy + 0.02, 0), (hx, hy, h - top)))
    parts.append(box_between((-hx + side, hy - 0.02, h - 0.35), (hx - side, hy, h - top)))  # modesty panel
    return Part("desk", merge(parts), (hx, hy), h, [Support(h, (0, 0), (hx, hy), 0.5)])


def chair(rng: np.random.Generator) -> Part:
    hx, hy = _u(rng, 0.2, 0.26), _u(rng, 0.2, 0.26)
    seat_h, back_h = _u(rng, 0.42, 0.48), _u(rng, 0.35, 0.5)
    seat_t, leg = 0.05, _u(rng, 0.03, 0.045)
    parts = [box((2 * hx, 2 * hy, seat_t), (0, 0, seat_h - seat_t / 2))]
    parts += _legs(hx, hy, seat_h - seat_t, leg, 0.01)
    parts.append(box_between((-hx, hy - 0.04, seat_h), (hx, hy, seat_h + back_h)))
    half_x = hx
    if rng.random() < 0.3:  # armrests, sticking out 2 cm on each side
        for sx in (-1, 1):
            parts.append(box_between((sx * hx - 0.02, -hy + 0.05, seat_h + 0.2), (sx * hx + 0.02, hy - 0.04, seat_h + 0.24)))
        half_x = hx + 0.02
    return Part("chair", merge(parts), (half_x, hy), seat_h + back_h)


def sofa(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.75, 1.2), _u(rng, 0.4, 0.5), _u(rng, 0.75, 0.9)
    seat, back, arm, arm_h = _u(rng, 0.4, 0.46), _u(rng, 0.15, 0.25), _u(rng, 0.12, 0.2), _u(rng, 0.55, 0.65)
    parts = [
        box_between((-hx + arm, -hy, 0), (hx - arm, hy - back, seat)),
        box_between((-hx + arm, hy - back, 0), (hx - arm, hy, h)),
        box_between((-hx, -hy, 0), (-hx + arm, hy, arm_h)),
        box_between((hx - arm, -hy, 0), (hx, hy, arm_h)),
    ]
    return Part("sofa", merge(parts), (hx, hy), h)


def bed(rng: np.random.Generator) -> Part:
    hx, hy = _u(rng, 0.45, 0.9), _u(rng, 0.95, 1.05)
    base, mattress, head = _u(rng, 0.25, 0.35), _u(rng, 0.15, 0.25), _u(rng, 0.8, 1.1)
    parts = [
        box_between((-hx, -hy, 0.05), (hx, hy - 0.06, base)),
        box_between((-hx + 0.02, -hy + 0.02, base), (hx - 0.02, hy - 0.08, base + mattress)),
        box_between((-hx, hy - 0.06, 0), (hx, hy, head)),
    ]
    return Part("bed", merge(parts), (hx, hy), head)


def cabinet(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.2, 0.6), _u(rng, 0.18, 0.3), _u(rng, 0.5, 2.0)
    parts = [box_between((-hx, -hy + 0.03, 0), (hx, hy, 0.08)), box_between((-hx, -hy, 0.08), (hx, hy, h))]
    for sx in ((-1, 1) if hx > 0.3 else (1,)):  # handles
        x = sx * 0.04 if hx > 0.3 else hx - 0.06
        parts.append(box_between((x - 0.01, -hy - 0.025, h * 0.6), (x + 0.01, -hy, h * 0.6 + 0.12)))
    supports = [Support(h, (0, 0), (hx, hy), 0.6)] if h < 1.3 else []
    return Part("cabinet", merge(parts), (hx, hy + 0.025), h, supports)


def bookshelf(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.3, 0.6), _u(rng, 0.13, 0.2), _u(rng, 1.2, 2.2)
    t = 0.02
    levels = np.linspace(0.05, h - t, int(rng.integers(3, 7)))
    parts = [
        box_between((-hx, -hy, 0), (-hx + t, hy, h)),
        box_between((hx - t, -hy, 0), (hx, hy, h)),
        box_between((-hx, hy - 0.01, 0), (hx, hy, h)),
        box_between((-hx, -hy, 0), (hx, hy, 0.05)),
    ]
    parts += [box_between((-hx + t, -hy, z - t), (hx - t, hy - 0.01, z)) for z in levels[1:]]
    inner = (hx - t - 0.01, hy - 0.02)
    supports = [Support(float(z0), (0, -0.005), inner, float(z1 - z0 - t - 0.01)) for z0, z1 in zip(levels[:-1], levels[1:])]
    supports.append(Support(h, (0, 0), (hx, hy), 0.3))
    return Part("bookshelf", merge(parts), (hx, hy), h, supports)


def storage_box(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.12, 0.3), _u(rng, 0.12, 0.3), _u(rng, 0.2, 0.6)
    return Part("box", box((2 * hx, 2 * hy, h), (0, 0, h / 2)), (hx, hy), h, [Support(h, (0, 0), (hx, hy), 0.6)])


def bin_(rng: np.random.Generator) -> Part:
    r, h, t = _u(rng, 0.12, 0.2), _u(rng, 0.3, 0.5), 0.01
    top = r * _u(rng, 1.0, 1.15)
    mesh = lathe([0, r, top, top - t, r - t, 0], [0, 0, h, h, t, t], 28)
    return Part("bin", mesh, (top, top), h, round=True)


def lamp(rng: np.random.Generator) -> Part:
    """A floor lamp: base disc, pole, conical shade."""
    base, pole_h = _u(rng, 0.12, 0.16), _u(rng, 1.3, 1.6)
    shade_lo, shade_hi, shade_h = _u(rng, 0.18, 0.25), _u(rng, 0.1, 0.15), _u(rng, 0.2, 0.3)
    z0 = pole_h - shade_h * 0.6
    parts = [
        cylinder(base, 0.03, 24),
        cylinder(0.012, pole_h, 8, 0.03),
        lathe([shade_lo, shade_hi, shade_hi - 0.005, shade_lo - 0.005], [z0, z0 + shade_h, z0 + shade_h, z0], 28),
    ]
    return Part("lamp", merge(parts), (shade_lo, shade_lo), z0 + shade_h, round=True)


def small_object(rng: np.random.Generator, max_height: float, max_half: float) -> Part | None:
    """A household item for a table or shelf: book/box, mug/can, bottle or bowl (class ``object``).

    None when nothing fits in ``max_height`` x ``2 max_half``.
    """
    kind = rng.choice(["box", "can", "bottle", "bowl"], p=[0.4, 0.25, 0.2, 0.15])
    if kind == "box":
        hx, hy, h = _u(rng, 0.03, 0.18), _u(rng, 0.03, 0.13), _u(rng, 0.03, 0.3)
        hx, hy, h = min(hx, max_half), min(hy, max_half), min(h, max_height - 0.01)
        part = Part("object", box((2 * hx, 2 * hy, h), (0, 0, h / 2)), (hx, hy), h)
    elif kind == "can":
        r, h = min(_u(rng, 0.03, 0.06), max_half), min(_u(rng, 0.08, 0.15), max_height - 0.01)
        part = Part("object", cylinder(r, h, 20), (r, r), h, round=True)
    elif kind == "bottle":
        r, h = min(_u(rng, 0.03, 0.05), max_half), min(_u(rng, 0.18, 0.32), max_height - 0.01)
        part = Part("object", bottle_mesh(r, h), (r, r), h, round=True)
    else:
        r, h = min(_u(rng, 0.06, 0.12), max_half), min(_u(rng, 0.04, 0.08), max_height - 0.01)
        part = Part("object", bowl_mesh(r, h), (r, r), h, round=True)
    return part if part.height >= 0.02 and min(part.half) >= 0.015 else None


def bottle_mesh(r: float, h: float) -> Mesh:
    neck = r * 0.35
    return lathe([0, r, r, neck, neck, 0], [0, 0, 0.62 * h, 0.8 * h, h, h], 20)


def bowl_mesh(r: float, h: float) -> Mesh:
    """An open bowl: outer wall up from a foot, inner wall back down, ``4 mm`` thick."""
    t = 0.004
    return lathe([0, 0.5 * r, 0.85 * r, r, r - t, 0.85 * r - t, 0.5 * r - t, 0], [0, 0, 0.45 * h, h, h, 0.45 * h + t, t, t], 24)


def refrigerator(rng: np.random.Generator) -> Part:
    hx, hy, h = _u(rng, 0.3, 0.45), _u(rng, 0.3, 0.37), _u(rng, 1.5, 1.9)
    split = h * _u(rng, 0.3, 0.4)
    parts = [box_between((-hx, -hy + 0.03, 0), (hx, hy, h))]
    x = hx - 0.06
    for z0, z1 in ((split - 0.3, split - 0.05), (split + 0.05, split + 0.4)):  # door handles
        parts.append(box_between((x - 0.015, -hy, z0), (x + 0.015, -hy + 0.03, z1)))
    return Part("refrigerator", merge(parts), (hx, hy), h)


def counter(rng: np.random.Generator) -> Part:
    """A kitchen counter: recessed plinth, cabinet body, worktop overhanging at the front."""
    hx, hy, h = _u(rng, 0.6, 1.5), _u(rng, 0.28, 0.33), _u(rng, 0.86, 0.92)
    parts = [
        box_between((-hx, -hy + 0.08, 0), (hx, hy, 0.1)),
        box_between((-hx, -hy + 0.03, 0.1), (hx, hy, h - 0.04)),
        box_between((-hx, -hy, h - 0.04), (hx, hy, h)),
    ]
    return Part("counter", merge(parts), (hx, hy), h, [Support(h, (0, 0), (hx, hy), 0.5)])


def toilet(rng: np.random.Generator) -> Part:
    """Pedestal and open bowl towards the front, cistern at the back."""
    hx, hy = _u(rng, 0.18, 0.21), _u(rng, 0.33, 0.38)
    seat, tank_h = _u(rng, 0.38, 0.43), _u(rng, 0.75, 0.85)
    r = hx - 0.005
    bowl_y = -hy + r
    pedestal = lathe([0, 0.11, 0.15, 0], [0, 0, seat - 0.06, seat - 0.06], 20).translated((0, bowl_y + 0.04, 0))
    bowl = lathe([0.15, r, r - 0.02, 0.07], [seat - 0.06, seat, seat, seat - 0.2], 24).translated((0, bowl_y, 0))
    tank = box_between((-hx, hy - 0.2, 0.25), (hx, hy, tank_h))
    stem = box_between((-0.08, bowl_y + r - 0.01, 0.25), (0.08, hy - 0.2, seat - 0.02))
    return Part("toilet", merge([pedestal, bowl, tank, stem]), (hx, hy), tank_h)


def sink(rng: np.random.Generator) -> Part:
    """A pedestal wash basin (an open bowl on a column)."""
    r, h = _u(rng, 0.2, 0.27), _u(rng, 0.8, 0.9)
    depth = _u(rng, 0.12, 0.18)
    parts = [cylinder(_u(rng, 0.07, 0.1), h - depth, 16), bowl_mesh(r, depth).translated((0, 0, h - depth))]
    return Part("sink", merge(parts), (r, r), h)


def bathtub(rng: np.random.Generator) -> Part:
    hx, hy, h, t = _u(rng, 0.7, 0.85), _u(rng, 0.35, 0.4), _u(rng, 0.5, 0.6), 0.06
    parts = [
        box_between((-hx, -hy, 0), (hx, hy, 0.08)),
        box_between((-hx, -hy, 0.08), (hx, -hy + t, h)),
        box_between((-hx, hy - t, 0.08), (hx, hy, h)),
        box_between((-hx, -hy + t, 0.08), (-hx + t, hy - t, h)),
        box_between((hx - t, -hy + t, 0.08), (hx, hy - t, h)),
    ]
    return Part("bathtub", merge(parts), (hx, hy), h)


FLOOR_FURNITURE: dict[str, Builder] = {
    "table": table, "desk": desk, "chair": chair, "sofa": sofa, "bed": bed, "cabinet": cabinet,
    "bookshelf": bookshelf, "box": storage_box, "bin": bin_, "lamp": lamp, "refrigerator": refrigerator,
    "counter": counter, "toilet": toilet, "sink": sink, "bathtub": bathtub,
}
# probability that a piece is put against a wall (otherwise free-standing or against a neighbour)
WALL_PREFERENCE: dict[str, float] = {
    "table": 0.2, "desk": 0.8, "chair": 0.05, "sofa": 0.7, "bed": 0.9, "cabinet": 0.9,
    "bookshelf": 0.95, "box": 0.3, "bin": 0.3, "lamp": 0.3, "refrigerator": 0.95, "counter": 1.0,
    "toilet": 1.0, "sink": 1.0, "bathtub": 1.0,
}


def table_lamp(rng: np.random.Generator) -> Part:
    """A desk lamp (class ``lamp``): base, stem, shade."""
    base, stem = _u(rng, 0.06, 0.09), _u(rng, 0.25, 0.4)
    shade_lo, shade_h = _u(rng, 0.09, 0.13), _u(rng, 0.12, 0.18)
    z0 = stem - shade_h * 0.5
    parts = [
        cylinder(base, 0.02, 20),
        cylinder(0.008, stem, 8, 0.02),
        lathe([shade_lo, shade_lo * 0.6, shade_lo * 0.6 - 0.004, shade_lo - 0.004], [z0, z0 + shade_h, z0 + shade_h, z0], 24),
    ]
    return Part("lamp", merge(parts), (shade_lo, shade_lo), z0 + shade_h, round=True)
