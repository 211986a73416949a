"""Reading and writing a cloud in every format icm3d handles, and checking it comes back.

    .venv/bin/python bench/bench_io.py [--points 1000000] [--repeat 3] [--formats ply,pcd,...]

Writes one cloud (``--points`` points: float32 xyz in a 10 m room, uint8 colours, float32
intensity, int32 instance and semantic labels) with ``io.write_scan`` in each format (PLY binary
and ASCII, PCD binary and ASCII, NPZ; LAS/LAZ through laspy and E57 through libE57Format, which
``write_scan`` does not write), reads it back with ``io.read_scan``, checks every value came back
(LAS/LAZ: coordinates to their 0.1 mm grid; E57 holds no labels: coordinates, colours and
intensity), and prints the best of ``--repeat`` write and read times and the file size. Not a
test: the figures depend on the host.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from icm3d_cli.io import read_scan, write_scan
from icm3d_cli.scan import Scan

FORMATS = ("ply", "ply-ascii", "pcd", "pcd-ascii", "npz", "las", "laz", "e57")


def make_cloud(n: int, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    return Scan(xyz=(rng.random((n, 3)) * [10.0, 8.0, 3.0]).astype(np.float32),
                rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
                instance=rng.integers(0, 50, n).astype(np.int32), semantic=rng.integers(-1, 20, n).astype(np.int32),
                extra={"intensity": rng.random(n).astype(np.float32)})


def write_las(path: Path, scan: Scan) -> None:
    import laspy

    header = laspy.LasHeader(point_format=7, version="1.4")
    header.scales, header.offsets = [1e-4] * 3, [0.0] * 3
    header.add_extra_dims([laspy.ExtraBytesParams(name=k, type=np.int32) for k in ("instance", "semantic")]
                          + [laspy.ExtraBytesParams(name="intensity_f", type=np.float32)])
    las = laspy.LasData(header)
    las.x, las.y, las.z = scan.xyz.astype(np.float64).T
    las.red, las.green, las.blue = (scan.rgb.astype(np.uint16) * 257).T
    las.instance, las.semantic, las.intensity_f = scan.instance, scan.semantic, scan.extra["intensity"]
    las.write(str(path))


def write_e57(path: Path, scan: Scan) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' E57 writer (libE57Format's nodes)
    from tests.io.e57_files import write_e57 as write

    fields = {f"cartesian{a}": ("double", scan.xyz[:, i]) for i, a in enumerate("XYZ")}
    fields.update({f"color{c}": ("int", scan.rgb[:, i]) for i, c in enumerate(("Red", "Green", "Blue"))})
    fields["intensity"] = ("single", scan.extra["intensity"])
    write(path, [{"fields": fields, "colour_limits": (0, 255)}])


def same(a: Scan, b: Scan, fmt: str) -> bool:
    if fmt == "e57":
        return bool(np.array_equal(b.xyz, a.xyz) and np.array_equal(b.rgb, a.rgb)
                    and np.array_equal(b.extra["intensity"], a.extra["intensity"]))
    if fmt in ("las", "laz"):
        xyz_ok = np.abs(b.xyz - a.xyz).max() <= 0.5e-4 + 1e-6
        extra_ok = np.array_equal(b.extra["intensity_f"], a.extra["intensity"])
    else:
        xyz_ok = np.array_equal(b.xyz, a.xyz)
        extra_ok = np.array_equal(b.extra["intensity"], a.extra["intensity"])
    return bool(xyz_ok and extra_ok and np.array_equal(b.rgb, a.rgb) and np.array_equal(b.instance, a.instance)
                and np.array_equal(b.semantic, a.semantic))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--formats", default=",".join(FORMATS), help=f"comma-separated, of {', '.join(FORMATS)}")
    args = parser.parse_args()
    scan = make_cloud(args.points)
    print(f"{args.points:,} points; best of {args.repeat}")
    print(f"{'format':<10} {'write s':>8} {'read s':>8} {'MB':>7}  values back")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in args.formats.split(","):
            suffix, ascii = fmt.split("-")[0], fmt.endswith("-ascii")
            path = Path(tmp) / f"cloud.{suffix}"
            writes, reads, back = [], [], None
            for _ in range(args.repeat):
                path.unlink(missing_ok=True)
                t0 = time.perf_counter()
                if suffix in ("las", "laz"):
                    write_las(path, scan)
                elif suffix == "e57":
                    write_e57(path, scan)
                else:
                    write_scan(path, scan, ascii=ascii)
                writes.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                back = read_scan(path, fields=None if suffix == "e57" else "instance=instance,semantic=semantic")
                reads.append(time.perf_counter() - t0)
            size = path.stat().st_size / 1e6
            print(f"{fmt:<10} {min(writes):8.2f} {min(reads):8.2f} {size:7.1f}  {'yes' if same(scan, back, suffix) else 'NO'}")


if __name__ == "__main__":
    main()
