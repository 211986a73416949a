"""What do tiling and block merging allow at best? Perfect blocks, merged as segment merges them (not a test).

    .venv/bin/python bench/oracle_merge.py --data scannet:../shared/data/scannet50k \
        --rooms scene0006,scene0007 [--model models/scannet-dev] [--min-share 0,0.025] [--json out.json]

Runs ``segment``'s pipeline on each scan (voxel thinning, tiling, block merging, labels carried
back to every point, with the model's block, voxel and merge settings) but replaces every
block's decoded instances by the ground truth: each labelled instance in the block's distinct
points is one block instance (score 1, its true class). Stuff classes (wall, floor) are no
instances, as in training. Then scores the scans with the ``evaluate`` metrics. The result is
the ceiling the blocks-then-merging design puts on a perfect network; ``--min-share`` also drops
the block instances holding less than that share of the block's points (a network trained with
``model.target_min_rows`` = share x points per block leaves such slivers out), to show what
that costs once overlapping blocks are merged.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def oracle_blocks(tiling, instance: np.ndarray, semantic: np.ndarray, min_points: int, min_share: float):
    """One :class:`BlockPrediction` per tile sample, its instances the true ones of its points."""
    from icm3d_cli.pipeline.merge import BlockPrediction

    for s in range(len(tiling)):
        rows = tiling.rows(s, s + 1, int(tiling.num_valid[s]))[0]
        inst = instance[rows]
        ids, local, counts = np.unique(inst, return_inverse=True, return_counts=True)
        keep = (ids > 0) & (counts >= max(min_points, min_share * len(rows)))
        block_id = np.zeros(len(ids), np.int32)
        block_id[keep] = np.arange(1, int(keep.sum()) + 1)
        label = block_id[local.reshape(-1)]
        classes = [int(np.bincount(np.maximum(semantic[rows][inst == i], 0)).argmax()) for i in ids[keep]]
        yield BlockPrediction(rows, label, np.maximum(semantic[rows], 0),
                              np.ones(int(keep.sum()), np.float32), np.array(classes, np.int32))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--rooms", default="")
    parser.add_argument("--synthetic-seed", type=int, default=9000)
    parser.add_argument("--model", default="scannet-dev", help="whose block, voxel and merge settings to use")
    parser.add_argument("--min-share", default="0", help="comma-separated shares of a block's points")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    from icm3d_cli.data.blocks import tile
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.metrics import EvalScan, evaluate
    from icm3d_cli.pipeline.merge import merge_blocks
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import SegmentOptions, voxel_thin
    from icm3d_cli.pipeline.train_data import training_scan
    from icm3d_cli.scan import Scan

    model = open_model(args.model)
    options = SegmentOptions()
    blocks = options.block_config(model)
    data = open_dataset(args.data, seed=args.synthetic_seed)
    scenes = data.scenes_in([r.strip() for r in args.rooms.split(",") if r.strip()])
    classes = list(data.class_names)
    exclude = [c for c in classes if c in data.stuff]
    results = {}
    for share in [float(v) for v in args.min_share.split(",")]:
        evals = []
        for ref in scenes:
            scan = ref.load()
            labels = training_scan(scan, data.stuff, False)
            mask = scan.finite_mask()
            local = scan.local_xyz()[mask]
            keep, owner = voxel_thin(local, options.voxel(model))
            sub = Scan(xyz=local[keep], rgb=None if scan.rgb is None else scan.rgb[mask][keep])
            tiling = tile(sub, blocks, seed=options.seed)
            inst_sub = labels.instance[mask][keep].astype(np.int64)
            sem_sub = scan.semantic[mask][keep].astype(np.int64)
            merged = merge_blocks(sub.xyz, oracle_blocks(tiling, inst_sub, sem_sub, options.min_instance_points(model), share),
                                  len(classes), voxel_size=options.merge_voxel_size,
                                  overlap_threshold=options.merge_overlap, min_points=options.min_instance_points(model))
            instance = np.zeros(scan.num_points, np.int32)
            semantic = np.full(scan.num_points, -1, np.int32)
            score = np.zeros(scan.num_points, np.float32)
            instance[mask] = merged.instance[owner]
            semantic[mask] = merged.semantic[owner]
            score[mask] = merged.score[owner]
            evals.append(EvalScan(scan.instance, scan.semantic, instance, semantic, score, name=ref.name))
        result = evaluate(evals, classes, exclude)
        ag = result["class_agnostic"]
        results[share] = ag
        print(f"min share {share:g}: class-agnostic AP {100 * ag['AP']:.1f}  AP50 {100 * ag['AP50']:.1f}  "
              f"AP25 {100 * ag['AP25']:.1f}  mCov {100 * ag['mCov']:.1f}  mPrec {100 * ag['mPrec']:.1f}  "
              f"mRec {100 * ag['mRec']:.1f}  ({len(evals)} scans)", flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"data": args.data, "rooms": args.rooms, "model": args.model,
                       "class_agnostic_by_min_share": {str(k): v for k, v in results.items()}}, f, indent=1)


if __name__ == "__main__":
    main()
