"""Benchmark the synthetic scan generator, and optionally render a preview picture.

    .venv/bin/python bench/bench_synthetic.py [--kind indoor] [--points 200000] [--repeat 5]
        [--preview docs/synthetic-indoor.png]

Prints one row per scan (seconds, points, instances) and the median. The preview is a headless
software rendering (numpy z-buffer, PNG written with zlib): colours on the left, instances on the
right, ceiling points left out so the room can be seen from above.
"""

from __future__ import annotations

import argparse
import statistics
import struct
import time
import zlib
from pathlib import Path

import numpy as np

from icm3d_cli.data.synthetic import generate_scan
from icm3d_cli.scan import Scan


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 image as an 8-bit RGB PNG."""
    h, w, _ = image.shape
    raw = b"".join(b"\x00" + image[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    path.write_bytes(png)


def splat(xyz: np.ndarray, colours: np.ndarray, eye: np.ndarray, target: np.ndarray, size: tuple[int, int], fov_deg: float = 55.0) -> np.ndarray:
    """Perspective point rendering with a z-buffer; each point covers 2 x 2 pixels."""
    w, h = size
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = xyz.astype(np.float64) - eye
    depth = rel @ forward
    ok = depth > 0.1
    f = (w / 2) / np.tan(np.radians(fov_deg) / 2)
    u = (rel[ok] @ right) / depth[ok] * f + w / 2
    v = -(rel[ok] @ up) / depth[ok] * f + h / 2
    col, d = colours[ok], depth[ok]
    image = np.full((h, w, 3), 255, dtype=np.uint8)
    zbuf = np.full(h * w, np.inf)
    for du in (0, 1):
        for dv in (0, 1):
            px, py = np.floor(u).astype(int) + du, np.floor(v).astype(int) + dv
            inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
            pix = py[inside] * w + px[inside]
            dd, cc = d[inside], col[inside]
            order = np.lexsort((dd, pix))  # nearest first within each pixel
            pix, dd, cc = pix[order], dd[order], cc[order]
            first = np.r_[True, pix[1:] != pix[:-1]]
            pix, dd, cc = pix[first], dd[first], cc[first]
            closer = dd < zbuf[pix]
            zbuf[pix[closer]] = dd[closer]
            image.reshape(-1, 3)[pix[closer]] = cc[closer]
    return image


def instance_colours(instance: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(7)
    table = rng.integers(40, 230, (int(instance.max()) + 1, 3)).astype(np.uint8)
    return table[instance]


def preview(scan: Scan, path: Path) -> None:
    assert scan.class_names is not None and scan.semantic is not None and scan.instance is not None
    names = scan.class_names
    lo, hi = scan.xyz.min(0).astype(np.float64), scan.xyz.max(0).astype(np.float64)
    keep = scan.semantic != (names.index("ceiling") if "ceiling" in names else -2)
    if "wall" in names:  # leave out the two walls between the camera and the room, and what hangs on them
        keep &= (scan.xyz[:, 0] > lo[0] + 0.16) & (scan.xyz[:, 1] > lo[1] + 0.16)
    if "floor" in names and "wall" not in names:  # tabletop: frame the table, not the whole floor
        frame = scan.xyz[scan.semantic != names.index("floor")]
        lo, hi = frame.min(0).astype(np.float64) - 0.15, frame.max(0).astype(np.float64) + 0.15
        keep &= np.all((scan.xyz[:, :2] >= lo[:2]) & (scan.xyz[:, :2] <= hi[:2]), axis=1)
    xyz = scan.xyz[keep]
    centre = (lo + hi) / 2
    span = float(np.linalg.norm(hi[:2] - lo[:2]))
    eye = np.array([centre[0] - 0.55 * span, centre[1] - 0.75 * span, hi[2] + 0.9 * span])
    target = np.array([centre[0], centre[1], lo[2] + 0.3 * (hi[2] - lo[2])])
    rgb = scan.rgb[keep] if scan.rgb is not None else np.full((len(xyz), 3), 128, np.uint8)
    left = splat(xyz, rgb, eye, target, (800, 600))
    right = splat(xyz, instance_colours(scan.instance[keep]), eye, target, (800, 600))
    write_png(path, np.concatenate([left, np.full((600, 8, 3), 255, np.uint8), right], axis=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="indoor", choices=["indoor", "tabletop"])
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preview", type=Path, help="write a preview PNG of the first scan here")
    args = parser.parse_args()

    generate_scan(args.kind, args.seed, 10_000, num_points=1000)  # warm-up: imports, Embree init
    times = []
    print(f"{'index':>5} {'seconds':>8} {'points':>8} {'instances':>9}")
    for i in range(args.repeat):
        t0 = time.perf_counter()
        scan = generate_scan(args.kind, args.seed, i, num_points=args.points)
        times.append(time.perf_counter() - t0)
        assert scan.instance is not None
        print(f"{i:>5} {times[-1]:>8.2f} {scan.num_points:>8} {int(scan.instance.max()):>9}")
        if i == 0 and args.preview is not None:
            preview(scan, args.preview)
    print(f"median {statistics.median(times):.2f} s per {args.kind} scan of {args.points} points")


if __name__ == "__main__":
    main()
