"""How crowded the training blocks of a dataset are: instances and positive cubes per block.

    .venv/bin/python bench/block_stats.py -c configs/scannet-dev.toml --data scannet:../shared/data/scannet50k
    .venv/bin/python bench/block_stats.py -c configs/indoor-synthetic.toml --data synthetic:indoor:2

Draws ``--blocks`` training samples exactly as ``icm3d train`` would with that config (random
scan, random augmented column, ICM-3D targets; ``pipeline/train_data.py``) and prints, per block
on average: the instances in it (objects cut by the column's border count as instances of
the block, as training sees them), the share of blocks without any, the positive cubes of the
cube-score target, and the instances with fewer than 50 of the block's rows.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--config", type=Path, required=True)
    parser.add_argument("--data", required=True, help="dataset spec, as train's --data")
    parser.add_argument("--blocks", type=int, default=200)
    args = parser.parse_args()

    from icm3d_cli.config import resolve_config
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.pipeline.train_data import BlockDataset

    config = resolve_config(args.config, [])
    blocks = BlockDataset(open_dataset(args.data, seed=config.data.synthetic_seed), config, args.blocks)
    instances, positives, small = [], [], []
    for i in range(args.blocks):
        targets = blocks[i].targets
        labels = targets.instance.numpy()
        _, rows = np.unique(labels[labels > 0], return_counts=True)
        instances.append(targets.num_instances)
        positives.append(int(targets.score.sum()))
        small.append(int((rows < 50).sum()))
    instances = np.array(instances)
    print(f"{args.data}: {args.blocks} blocks of {config.model.points_per_block} rows; per block: "
          f"{instances.mean():.2f} instances (median {np.median(instances):.0f}, {np.mean(instances == 0):.0%} of blocks "
          f"without any), {np.mean(positives):.1f} positive cubes, {np.mean(small):.2f} instances under 50 rows")


if __name__ == "__main__":
    main()
