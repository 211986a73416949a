"""Accuracy and cost of ``segment`` over the thinning voxel size (why models default to 4 cm).

    .venv/bin/python bench/voxel_size.py [--model models/indoor-synthetic] [--voxels 0.02,0.03,0.04,0.05,0.06]
        [--threads 1] [--json bench/results/voxel.json]

For each voxel size it segments two sets of held-out synthetic indoor rooms (synthetic seed 9000,
never trained on) and scores them with the evaluate metrics (class-agnostic; stuff excluded):

- ``default``: 4 rooms at the sensor's default 200,000 points (the density the model trained at);
- ``dense``: 2 rooms at 1,000,000 points (a denser scanner).

It prints AP50 / AP25 / mCov / mPrec / mRec, network samples per scan and seconds per scan (in
this process, one torch thread by default; compare seconds only within one run).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SETS = {"default": (4, None), "dense": (2, 1_000_000)}
SEED = 9000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(REPO / "models" / "indoor-synthetic"))
    ap.add_argument("--voxels", default="0.02,0.03,0.04,0.05,0.06")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    import torch

    from icm3d_cli.data.classes import INDOOR_STUFF
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.metrics import EvalScan, evaluate
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan

    torch.set_num_threads(args.threads)
    model = open_model(args.model)
    rows = []
    print("| scans | voxel (m) | AP50 | AP25 | mCov | mPrec | mRec | samples / scan | s / scan |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, (count, points) in SETS.items():
        scans = [generate_scan("indoor", SEED, i, num_points=points) for i in range(count)]
        stuff = [c for c in scans[0].class_names if c in INDOOR_STUFF]
        for voxel in (float(v) for v in args.voxels.split(",") if v):
            evals, seconds, samples = [], 0.0, 0.0
            for scan in scans:
                t0 = time.perf_counter()
                seg, timings = segment_scan(scan, model, SegmentOptions(voxel_size=voxel))
                seconds += time.perf_counter() - t0
                samples += timings["blocks"]
                evals.append(EvalScan(scan.instance, scan.semantic, seg.instance, seg.semantic, seg.score))
            agnostic = evaluate(evals, scans[0].class_names, stuff)["class_agnostic"]
            row = {"scans": name, "points": scans[0].num_points, "voxel": voxel,
                   **{k: agnostic[k] for k in ("AP50", "AP25", "mCov", "mPrec", "mRec")},
                   "samples_per_scan": samples / count, "seconds_per_scan": seconds / count}
            rows.append(row)
            pct = lambda k: f"{100 * row[k]:.1f}"  # noqa: E731
            print(f"| {name} ({count} x {row['points']:,} points) | {voxel:g} | {pct('AP50')} | {pct('AP25')} | "
                  f"{pct('mCov')} | {pct('mPrec')} | {pct('mRec')} | {row['samples_per_scan']:.0f} | "
                  f"{row['seconds_per_scan']:.1f} |", flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"command": "python " + " ".join(sys.argv), "model": args.model, "threads": args.threads, "rows": rows}
        args.json.write_text(json.dumps(doc, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
