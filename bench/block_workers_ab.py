"""Interleaved A/B: one scan's blocks in this process alone, or shared with block workers
(``segment --block-workers``; :mod:`icm3d_cli.pipeline.block_workers`).

    .venv/bin/python bench/block_workers_ab.py [--points 1000000] [--repeat 3] [--helpers 1] [--start fork|spawn] [--model NAME]

One synthetic 48 m² room (6.93 m x 6.93 m, the area of the 8 m x 6 m room of
``bench_segment.py``), segmented in one process
with and without helpers in turn, ``--repeat`` times each; the helpers are started (and have
opened the model) before the first timed run. Prints the wall seconds of each run and of its
``windows`` stage (every block through network and decoder), the seconds per stage summed
over the processes, the samples the helpers took, and whether the labels are identical (they
must be). Run with ``OMP_NUM_THREADS=1`` to keep this process's k-d tree searches on one thread.
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--helpers", type=int, default=1)
    parser.add_argument("--model", default="indoor-synthetic")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--start", default="fork", choices=("fork", "spawn"), help="how helpers start (fork: before any work here)")
    args = parser.parse_args()

    import torch

    from icm3d_cli.allocator import keep_freed_memory
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.pipeline.block_workers import BlockWorkers
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan

    torch.set_num_threads(args.threads)
    keep_freed_memory()
    model = open_model(args.model)
    scan = generate_scan("indoor", 0, 0, num_points=args.points, room_size=(6.93, 6.93))
    labels = {}
    with BlockWorkers(model, args.helpers, threads=args.threads, start=args.start) as helpers:
        while not helpers.capacity(model):  # started and holding the model
            time.sleep(0.1)
        for rep in range(args.repeat):
            for shared in (False, True):
                t0 = time.perf_counter()
                seg, timings = segment_scan(scan, model, SegmentOptions(), workers=helpers if shared else None)
                seconds = time.perf_counter() - t0
                labels[shared] = seg
                stages = " ".join(f"{k} {timings[k]:.2f}" for k in ("neighbourhoods", "network", "decode"))
                name = f"{args.helpers} helper(s)" if shared else "alone      "
                print(f"run {rep + 1} {name} {seconds:6.2f} s, windows {timings['windows']:5.2f} s  (summed s: {stages}; "
                      f"helpers took {timings.get('helper_samples', 0):.0f} of {timings['blocks']:.0f} samples)", flush=True)
    a, b = labels[False], labels[True]
    same = (a.instance == b.instance).all() and (a.semantic == b.semantic).all() and (a.score == b.score).all()
    print("identical labels:", bool(same))


if __name__ == "__main__":
    main()
