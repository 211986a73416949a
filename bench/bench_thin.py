"""Voxel thinning of a whole scan (``segment``'s first step), and what fresh memory costs here.

    .venv/bin/python bench/bench_thin.py [--points 10000000] [--voxel 0.04] [--repeat 3]

Thins the 48 m² synthetic room of ``bench_segment.py`` (``--points`` points) with
``pipeline.segment.voxel_thin`` (a cell table while the grid is small) and, for comparison, with
the sorting method it replaced (``np.unique`` over the packed cell keys, as ``voxel_thin`` still
does for sparse grids), checks both give the same arrays, and prints the best and worst of
``--repeat`` runs, with the CLI's allocator setting applied (as ``icm3d`` runs). Then, in fresh
processes, the seconds to allocate and fill a 240 MB array three times in a row with glibc's
defaults and with that setting: on a VM whose memory is backed lazily, first-touching fresh pages
dominates such whole-scan steps.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

PROBE = """
import sys, time
import numpy as np
if sys.argv[1] == "tuned":
    from icm3d_cli.allocator import keep_freed_memory
    keep_freed_memory()
out = []
for _ in range(3):
    t = time.perf_counter(); a = np.ones(30_000_000); out.append(time.perf_counter() - t); del a
print(" ".join(f"{s:.3f}" for s in out))
"""


def sort_thin(xyz: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """The sorting method: first point of each cell by ``np.unique`` of the packed keys."""
    cells = np.floor((xyz - xyz.min(axis=0)) / voxel_size).astype(np.int64)
    dims = cells.max(axis=0) + 1
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, first, owner = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order], rank[owner.reshape(-1)]


def timed(fn, repeat: int):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), max(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10_000_000)
    parser.add_argument("--voxel", type=float, default=0.04)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    from icm3d_cli.allocator import keep_freed_memory
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.pipeline.segment import voxel_thin

    keep_freed_memory()
    xyz = generate_scan("indoor", 0, 0, num_points=args.points, room_size=(6.93, 6.93)).local_xyz()
    lo, hi, table = timed(lambda: voxel_thin(xyz, args.voxel), args.repeat)
    print(f"voxel_thin (cell table), {args.points:,} points -> {len(table[0]):,}: best {lo:.2f} s, worst {hi:.2f} s")
    lo, hi, sort = timed(lambda: sort_thin(xyz, args.voxel), args.repeat)
    print(f"sorting (np.unique):                      best {lo:.2f} s, worst {hi:.2f} s")
    print("same arrays:", bool(np.array_equal(table[0], sort[0]) and np.array_equal(table[1], sort[1])))
    for mode in ("glibc", "tuned"):
        out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout.strip()
        print(f"allocate + fill 240 MB three times ({'glibc defaults' if mode == 'glibc' else 'icm3d allocator'}): {out} s")


if __name__ == "__main__":
    main()
