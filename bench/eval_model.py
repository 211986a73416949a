"""Evaluate a model folder on a dataset: segment every scan, score it with the evaluate metrics.

    .venv/bin/python bench/eval_model.py --model models/indoor-synthetic \
        --data synthetic:indoor:4 --synthetic-seed 9000 [--json out.json]
    .venv/bin/python bench/eval_model.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007 --map scannet20

The model cards' figures come from this script. ``--map`` moves the model's predicted classes
onto the dataset's class list (``scannet20``: the synthetic indoor classes onto ScanNet's 20, see
``data/classes.py``); the dataset's stuff classes (wall, floor, ...) are excluded from the
instance metrics, as the benchmarks do.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from icm3d_cli.data.classes import INDOOR_TO_S3DIS, INDOOR_TO_SCANNET20
from icm3d_cli.data.datasets import open_dataset
from icm3d_cli.metrics import EvalScan, evaluate
from icm3d_cli.pipeline.models import open_model
from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan

MAPS = {"scannet20": INDOOR_TO_SCANNET20, "s3dis": INDOOR_TO_S3DIS}


def class_lut(model_classes: list[str], target: list[str], mapping: dict | None) -> np.ndarray:
    """Model class index -> dataset class index (-1 = no counterpart); last entry maps -1."""
    lut = np.full(len(model_classes) + 1, -1, np.int64)
    for i, name in enumerate(model_classes):
        dest = mapping.get(name) if mapping is not None else name
        if dest in target:
            lut[i] = target.index(dest)
    return lut


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--synthetic-seed", type=int, default=9000)
    parser.add_argument("--rooms", default="", help="comma-separated room names or prefixes to keep")
    parser.add_argument("--map", choices=sorted(MAPS), default=None)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    model = open_model(args.model)
    data = open_dataset(args.data, seed=args.synthetic_seed)
    scenes = data.scenes
    if args.rooms:
        keep = [r.strip() for r in args.rooms.split(",") if r.strip()]
        scenes = tuple(s for s in scenes if any(s.room == k or s.room.startswith(k) for k in keep))
    target = list(data.class_names)
    lut = class_lut(model.class_names, target, MAPS.get(args.map) if args.map else None)
    evals, seconds, points = [], 0.0, 0
    for ref in scenes:
        scan = ref.load()
        t0 = time.perf_counter()
        seg, _ = segment_scan(scan, model, SegmentOptions())
        seconds += time.perf_counter() - t0
        points += scan.num_points
        pred_sem = lut[seg.semantic]  # -1 indexes the last entry, which is -1
        evals.append(EvalScan(scan.instance, scan.semantic, seg.instance, pred_sem, seg.score, name=ref.name))
        print(f"{ref.name}: {scan.num_points} points, {len(seg.instances)} instances, {time.perf_counter() - t0:.1f} s", flush=True)
    exclude = [c for c in target if c in data.stuff]
    result = evaluate(evals, target, exclude)
    result["model"] = {"name": model.name, "sha256": model.sha256}
    result["data"] = {"spec": args.data, "synthetic_seed": args.synthetic_seed, "scans": [s.name for s in scenes],
                      "excluded": exclude, "map": args.map, "seconds": round(seconds, 1), "points": points}
    ag, sc, s3 = result["class_agnostic"], result["scannet"], result["s3dis"]
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
    print("class-agnostic  AP " + pct(ag["AP"]) + "  AP50 " + pct(ag["AP50"]) + "  AP25 " + pct(ag["AP25"])
          + "  mCov " + pct(ag["mCov"]) + "  mWCov " + pct(ag["mWCov"]) + "  mPrec " + pct(ag["mPrec"]) + "  mRec " + pct(ag["mRec"]))
    print("per class       mAP " + pct(sc["mAP"]) + "  AP50 " + pct(sc["AP50"]) + "  AP25 " + pct(sc["AP25"])
          + "  mCov " + pct(s3["mCov"]) + "  mPrec " + pct(s3["mPrec"]) + "  mRec " + pct(s3["mRec"])
          + "  mIoU " + pct(result["semantic"]["mIoU"]))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
