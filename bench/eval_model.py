"""Evaluate a model folder on a dataset (what the model cards report), with an optional class map.

    .venv/bin/python bench/eval_model.py --model models/indoor-synthetic \
        --data synthetic:indoor:4 --synthetic-seed 9000 [--json out.json]
    .venv/bin/python bench/eval_model.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007 --map scannet20

Like ``icm3d evaluate --model --data`` (both call ``pipeline.evaluate.evaluate_model``), plus
``--rooms`` and ``--map``, which moves the model's classes onto the dataset's list (``scannet20``:
the synthetic indoor classes onto ScanNet's 20, see ``data/classes.py``).
"""

from __future__ import annotations

import argparse
import json

from icm3d_cli.data.classes import INDOOR_TO_S3DIS, INDOOR_TO_SCANNET20
from icm3d_cli.pipeline.evaluate import evaluate_model
from icm3d_cli.pipeline.models import open_model
from icm3d_cli.pipeline.segment import SegmentOptions

MAPS = {"scannet20": INDOOR_TO_SCANNET20, "s3dis": INDOOR_TO_S3DIS}


def add_model_data_arguments(parser: argparse.ArgumentParser, class_map: bool = True) -> None:
    """``--model --data --synthetic-seed --rooms`` (and ``--map``), shared with the other benches
    that run a model on a dataset."""
    parser.add_argument("--model", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--synthetic-seed", type=int, default=9000)
    parser.add_argument("--rooms", default="", help="comma-separated room names or prefixes to keep")
    if class_map:
        parser.add_argument("--map", choices=sorted(MAPS), default=None)


def training_samplers(args: argparse.Namespace, config, scans: int) -> list:
    """Block samplers with training augmentation over the first ``scans`` scans of ``--data`` /
    ``--rooms``, each scan as training sees it (stuff classes background), cut as ``config``'s
    model cuts blocks."""
    from icm3d_cli.data.blocks import AugmentConfig, BlockSampler
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.pipeline.models import block_config_for
    from icm3d_cli.pipeline.train_data import training_scan

    data = open_dataset(args.data, seed=args.synthetic_seed)
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    return [BlockSampler(training_scan(ref.load(), data.stuff, False), block_config_for(config), AugmentConfig())
            for ref in list(data.scenes_in(rooms))[:scans]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(parser)
    parser.add_argument("--voxel-size", type=float, default=None, help="segment's --voxel-size (default: the model's)")
    parser.add_argument("--score-threshold", type=float, default=None, help="segment's --score-threshold (default: the model's)")
    parser.add_argument("--nms-iou", type=float, default=None, help="segment's --nms-iou (default: the model's)")
    parser.add_argument("--stride", type=float, default=None, help="segment's --stride (default: the model's)")
    parser.add_argument("--merge-overlap", type=float, default=None,
                        help="segment's block-merging adoption threshold (default: segment's)")
    parser.add_argument("--pad-blocks", action=argparse.BooleanOptionalAction, default=None,
                        help="run every sample at the model's full points per block (default: segment's)")
    parser.add_argument("--drop-colour", action="store_true",
                        help="segment every scan without its colours (the model sees its no-colour value)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    result = evaluate_model(open_model(args.model), args.data, "all", args.synthetic_seed, rooms or None,
                            MAPS.get(args.map) if args.map else None,
                            progress=lambda k, n, name: print(f"[{k}/{n}] {name}", flush=True),
                            options=SegmentOptions(voxel_size=args.voxel_size, score_threshold=args.score_threshold,
                                                   nms_iou=args.nms_iou, stride=args.stride,
                                                   **({} if args.merge_overlap is None else {"merge_overlap": args.merge_overlap}),
                                                   **({} if args.pad_blocks is None else {"pad_blocks": args.pad_blocks})),
                            drop_colour=args.drop_colour)
    result["data"]["map"] = args.map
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
