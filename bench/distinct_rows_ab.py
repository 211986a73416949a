"""Interleaved A/B: padded windows through the network on all their rows, or on their distinct
points with row multiplicities (``SegmentOptions.pad_blocks``; the default since session 4).

    .venv/bin/python bench/distinct_rows_ab.py [--points 1000000] [--repeat 2] [--model PATH] [--threads 1]

One synthetic 48 m² room (the 8 m x 6 m room of ``bench_segment.py``), segmented in one process
with each setting in turn ``--repeat`` times; prints the seconds per stage of each run, the
distinct points per window, and whether the two settings gave identical labels (they must).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--model", default="indoor-synthetic")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()

    import torch

    from icm3d_cli.allocator import keep_freed_memory
    from icm3d_cli.data.blocks import tile
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan, voxel_thin
    from icm3d_cli.scan import Scan

    torch.set_num_threads(args.threads)
    keep_freed_memory()
    scan = generate_scan("indoor", 0, 0, num_points=args.points, room_size=(6.93, 6.93))
    model = open_model(args.model)
    local = scan.local_xyz()
    keep, _ = voxel_thin(local, SegmentOptions().voxel(model))
    distinct = tile(Scan(xyz=local[keep]), model.blocks).num_valid
    print(f"{args.points:,} points, {len(distinct)} windows of {model.blocks.num_points} rows; distinct points per "
          f"window: mean {distinct.mean():.0f}, median {np.median(distinct):.0f} ({distinct.sum() / distinct.size / model.blocks.num_points:.0%} of the rows)")
    labels = {}
    for rep in range(args.repeat):
        for pad in (True, False):
            t0 = time.perf_counter()
            seg, timings = segment_scan(scan, model, SegmentOptions(pad_blocks=pad))
            seconds = time.perf_counter() - t0
            labels[pad] = seg
            stages = " ".join(f"{k} {timings[k]:.2f}" for k in ("thin", "neighbourhoods", "network", "decode", "merge"))
            print(f"run {rep + 1} {'padded  ' if pad else 'distinct'} {seconds:6.2f} s  ({stages}; {len(seg.instances)} instances)", flush=True)
    a, b = labels[True], labels[False]
    same = (a.instance == b.instance).all() and (a.semantic == b.semantic).all() and np.allclose(a.score, b.score, rtol=1e-5)
    print("identical labels:", bool(same))


if __name__ == "__main__":
    main()
