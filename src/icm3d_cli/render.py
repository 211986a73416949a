"""Headless pictures: point clouds coloured by label, seen from the top and obliquely.

Uses matplotlib's Agg backend (no display needed). Points are drawn back to front in an
orthographic view (painter's order), which is fast and reads well for rooms and tabletops.
"""

from __future__ import annotations

import colorsys
from pathlib import Path

import numpy as np

GREY = np.array([170, 170, 170], dtype=np.uint8)


def palette(n: int) -> np.ndarray:
    """``(n, 3)`` uint8 distinct colours, the same for every call (golden-ratio hue steps)."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    sat = 0.55 + 0.35 * ((np.arange(n) // 7) % 2)
    val = 0.95 - 0.25 * ((np.arange(n) // 3) % 2)
    rgb = [colorsys.hsv_to_rgb(h, s, v) for h, s, v in zip(hues, sat, val)]
    return (np.array(rgb, dtype=np.float64).reshape(n, 3) * 255).round().astype(np.uint8)


def label_colours(labels: np.ndarray, background: np.ndarray = GREY) -> np.ndarray:
    """``(N, 3)`` uint8: a palette colour per label value > 0 (by value, so the same id has the
    same colour in every picture), ``background`` for labels <= 0."""
    labels = np.asarray(labels)
    out = np.tile(background, (len(labels), 1))
    positive = labels > 0
    if positive.any():
        colours = palette(int(labels.max()) + 1)
        out[positive] = colours[labels[positive]]
    return out


def _project(xyz: np.ndarray, azimuth_deg: float, elevation_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic screen coordinates (u, v) and depth for a camera looking at the cloud."""
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    right = np.array([np.cos(a), np.sin(a), 0.0])
    forward = np.array([-np.sin(a) * np.cos(e), np.cos(a) * np.cos(e), -np.sin(e)])
    up = np.cross(right, forward)
    centred = xyz - xyz.mean(axis=0)
    screen = np.stack([centred @ right, centred @ up], axis=1)
    return screen, centred @ forward


def render_views(
    xyz: np.ndarray,
    colours: np.ndarray,
    path: str | Path,
    title: str | None = None,
    max_points: int = 250_000,
    overwrite: bool = False,
) -> Path:
    """Write a PNG with a top view and an oblique view of the (finite) points, atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icm3d_cli.io.atomic import atomic_path

    finite = np.isfinite(xyz).all(axis=1)
    xyz = np.asarray(xyz[finite], dtype=np.float64)
    colours = np.asarray(colours)[finite]
    if len(xyz) > max_points:  # an evenly spread, deterministic subset
        pick = np.linspace(0, len(xyz) - 1, max_points).astype(np.int64)
        xyz, colours = xyz[pick], colours[pick]
    size = float(np.clip(300_000 / max(len(xyz), 1), 0.8, 8.0))
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.5), dpi=110)
    views = (("top", 0.0, 90.0), ("oblique", -35.0, 35.0))
    for ax, (name, azimuth, elevation) in zip(axes, views):
        if name == "top":
            screen, depth = xyz[:, :2] - xyz[:, :2].mean(axis=0), -xyz[:, 2]
        else:
            screen, depth = _project(xyz, azimuth, elevation)
        order = np.argsort(-depth, kind="stable")  # far first
        ax.scatter(screen[order, 0], screen[order, 1], c=colours[order] / 255.0, s=size, linewidths=0, marker="s")
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(name)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path, overwrite) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(path)


def plot_curves(metrics_jsonl: str | Path, path: str | Path) -> Path | None:
    """Training curves from a run's ``metrics.jsonl``: loss terms (left) and validation metrics
    (right) over steps, written atomically. None when the log holds no training line yet."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icm3d_cli.io.atomic import atomic_path

    rows = [json.loads(ln) for ln in Path(metrics_jsonl).read_text(encoding="utf-8").splitlines() if ln.strip()]
    train = [r for r in rows if r.get("kind") == "train"]
    val = [r for r in rows if r.get("kind") == "val"]
    if not train:
        return None
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=100)
    for key in ("total", "score", "category", "semantic"):
        if key in train[0]:
            left.plot([r["step"] for r in train], [r[key] for r in train], label=key)
    left.set_xlabel("step")
    left.set_ylabel("loss")
    left.set_yscale("log")
    left.legend()
    left.set_title("training loss")
    for key in ("AP50", "AP", "mCov", "mIoU"):
        pts = [(r["step"], r[key]) for r in val if r.get(key) is not None]
        if pts:
            right.plot(*zip(*pts), marker="o", label=key)
    right.set_xlabel("step")
    right.set_ylim(0, 1)
    right.set_title("validation (class-agnostic AP/AP50/mCov; mIoU)")
    if val:
        right.legend()
    fig.tight_layout()
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(path)
