"""Test-time BatchNorm statistics (AdaBN): a model folder's running statistics recomputed on the
windows ``segment`` would cut from some scans, labels unused (not a test; a probe of whether the
synthetic-to-real gap is one of feature statistics).

    .venv/bin/python bench/adapt_batchnorm.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --out /tmp/adabn
    .venv/bin/python bench/eval_model.py --model /tmp/adabn --data scannet:../shared/data/scannet50k --map scannet20

Every BatchNorm layer's statistics are reset and re-estimated as the plain average over batches
of ``--batch`` padded windows (the model's own thinning, tiling and features, as ``segment``
builds them) of every scan of ``--data`` (``--rooms`` to keep some); the weights are unchanged.
The new folder is written like any model folder, so ``bench/eval_model.py`` and ``icm3d
segment -m`` take it. Statistics taken from the very scans that are then scored are a
transductive, label-free adaptation: report them as such.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_model import add_model_data_arguments  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(parser, class_map=False)
    parser.add_argument("--batch", type=int, default=8, help="windows per statistics batch")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import torch

    from icm3d_cli.data.blocks import tile
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model.checkpoint import load_model, read_model_config, save_model
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import SegmentOptions, voxel_thin
    from icm3d_cli.pipeline.windows import network_inputs, num_batches, window_arrays
    from icm3d_cli.scan import Scan

    network, config = load_model(args.model)
    _, doc = read_model_config(args.model)
    model, options = open_model(args.model), SegmentOptions()
    data = open_dataset(args.data, seed=args.synthetic_seed)
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    if rooms:
        data = dataclasses.replace(data, scenes=data.scenes_in(rooms))
    norms = [m for m in network.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        raise SystemExit(f"{args.model} has no BatchNorm layers")
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # a plain average over every batch
    network.train()
    windows, start = 0, time.perf_counter()
    with torch.no_grad():
        for scan in data:
            local = scan.local_xyz()
            keep, _ = voxel_thin(local, options.voxel(model))
            sub = Scan(xyz=local[keep], rgb=None if scan.rgb is None else scan.rgb[keep])
            tiling = tile(sub, options.block_config(model), seed=options.seed)
            for k in range(num_batches(tiling, args.batch, True)):
                batch = network_inputs(window_arrays(tiling, k, args.batch, True), config)
                network(batch.features, batch.neighbourhoods)
                windows += batch.stop - batch.start
    network.eval()
    metadata = dict(doc.get("metadata", {}), batchnorm_statistics={"data": args.data, "rooms": rooms, "windows": windows})
    save_model(args.out, network, config, metadata)
    print(f"{len(data)} scans, {windows} windows, {time.perf_counter() - start:.0f} s -> {args.out}")


if __name__ == "__main__":
    main()
