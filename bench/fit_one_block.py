"""Can the instance heads fit one real training block? (capacity per block vs. generalisation)

    .venv/bin/python bench/fit_one_block.py -c configs/scannet-dev.toml --data scannet:../shared/data/scannet50k \
        --init models/indoor-synthetic --steps 300

Takes the first training sample (as ``icm3d train`` draws them with that config) holding at least
``--min-instances`` instances, then runs ``--steps`` Adam steps on that one block alone, printing
the loss terms, the mean predicted score at its positive cubes against the best negative, and,
every 100 steps, the best IoU of a decoded instance for each ground-truth instance. A block that
is fitted in a few hundred steps while whole scans are not says the heads have the capacity and
the limit is learning across blocks (data, budget), not the formulation.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def best_ious(found: list, instance: np.ndarray, ids: np.ndarray) -> list[float]:
    out = []
    for k in ids:
        gt = set(np.flatnonzero(instance == k).tolist())
        ious = [len(gt & set(f.points.tolist())) / len(gt | set(f.points.tolist())) for f in found]
        out.append(round(max(ious, default=0.0), 2))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--config", type=Path, required=True)
    parser.add_argument("--data", required=True, help="dataset spec, as train's --data")
    parser.add_argument("--init", default="", help="model folder to start from (else fresh weights)")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--min-instances", type=int, default=4)
    parser.add_argument("--set", dest="sets", action="append", default=[], help="config override, as train's --set")
    args = parser.parse_args()

    import torch

    from icm3d_cli.config import resolve_config
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model.decode import DecodeSettings, decode_block
    from icm3d_cli.model.losses import compute_losses
    from icm3d_cli.model.network import build_network, infer
    from icm3d_cli.pipeline.init_weights import init_from_model
    from icm3d_cli.pipeline.train_data import BlockDataset, collate

    config = resolve_config(args.config, args.sets)
    data = open_dataset(args.data, seed=config.data.synthetic_seed)
    config = config.with_data_classes(data.class_names)
    torch.manual_seed(config.run.seed)
    net = build_network(config.model)
    if args.init:
        print(init_from_model(net, list(config.model.class_names), args.init, (), config.model.feature_names).describe(args.init))
    blocks = BlockDataset(data, config, 1000)
    sample = next((blocks[i] for i in range(1000) if blocks[i].targets.num_instances >= args.min_instances), None)
    if sample is None:
        raise SystemExit(f"no block with {args.min_instances} instances among the first 1000 samples")
    features, nb, targets = collate([sample])
    t = targets[0]
    print(f"block: {t.num_instances} instances, {int(t.score.sum())} positive cubes, {len(sample.features)} rows")
    settings = DecodeSettings.from_config(config.model)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    instance = t.instance.numpy()

    def report(step: int) -> None:
        pred = infer(net.eval(), features, nb).select(0)
        found = decode_block(pred, settings)
        print(f"step {step}: {len(found)} decoded, best IoU per ground-truth instance {best_ious(found, instance, t.instance_ids)}", flush=True)

    report(0)
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        net.train()
        out = net(features, nb)
        terms = compute_losses(out, targets, config.loss)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        if step % 25 == 0:
            p = torch.sigmoid(out.score_logits[0].detach().float())
            pos = t.score > 0
            losses = " ".join(f"{k} {float(v.detach()):.3f}" for k, v in terms.items())
            print(f"{step:4d} {losses}  score: positive mean {float(p[pos].mean()):.2f}, best negative "
                  f"{float(p[~pos].max()):.2f}  ({time.perf_counter() - start:.0f} s)", flush=True)
        if step % 100 == 0 or step == args.steps:
            report(step)


if __name__ == "__main__":
    main()
