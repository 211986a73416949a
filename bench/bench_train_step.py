"""Where a training step's time goes, on this CPU (not a test; prints one line per round).

    .venv/bin/python bench/bench_train_step.py -c configs/scannet-dev.toml --data scannet:../shared/data/scannet50k \
        [--threads 2] [--steps 10] [--rounds 2] [--set model.norm=block]

Builds the training batches as ``icm3d train`` draws them (``data``: blocks, augmentation,
neighbourhoods and targets, which training runs in its DataLoader worker) and times, per step of
``optim.batch_size`` blocks, in milliseconds: ``data``, ``forward``, ``loss``, ``backward`` and the
optimiser ``step`` (means over ``--steps`` steps after two warm-up steps), and the cube score
head's pooling alone (forward and backward on a batch's real cube neighbours). Each round runs the cube
score head's pooling with its training backward (``heads.MeanPool``) and then, for comparison,
with torch's own ``embedding_bag`` backward, alternating, so both see the same machine load.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
import torch.nn.functional as F


def time_steps(config, pool, steps: int) -> dict[str, float]:
    from icm3d_cli.model.losses import compute_losses
    from icm3d_cli.model.network import build_network
    from icm3d_cli.pipeline.train_data import collate

    torch.manual_seed(0)
    net = build_network(config.model)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    bs = config.optim.batch_size
    totals = dict.fromkeys(("data", "forward", "loss", "backward", "step"), 0.0)
    for i in range(steps + 2):
        t0 = time.perf_counter()
        features, nb, targets = collate([pool[i * bs + j] for j in range(bs)])
        t1 = time.perf_counter()
        net.train()
        out = net(features, nb)
        t2 = time.perf_counter()
        losses = compute_losses(out, targets, config.loss)
        t3 = time.perf_counter()
        opt.zero_grad()
        losses["total"].backward()
        t4 = time.perf_counter()
        opt.step()
        t5 = time.perf_counter()
        if i >= 2:
            for key, a, b in (("data", t0, t1), ("forward", t1, t2), ("loss", t2, t3), ("backward", t3, t4), ("step", t4, t5)):
                totals[key] += (b - a) * 1000.0 / steps
    return totals


def time_pool(config, pool, repeat: int = 10) -> float:
    """Milliseconds for the cube pool alone, forward and backward, on one training batch's real
    cube neighbours (values of the first score layer's width)."""
    from icm3d_cli.model.network import build_network
    from icm3d_cli.pipeline.train_data import collate

    head = build_network(config.model).score
    _, nb, _ = collate([pool[j] for j in range(config.optim.batch_size)])
    b, n = nb.xyz.shape[:2]
    values = torch.randn(b, n, config.model.score_widths[0], requires_grad=True)
    times = []
    for i in range(repeat + 2):
        t0 = time.perf_counter()
        head.pool(values, nb.cube_idx).sum().backward()
        if i >= 2:
            times.append((time.perf_counter() - t0) * 1000.0)
    return sum(times) / len(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--config", type=Path, required=True)
    parser.add_argument("--data", required=True, help="dataset spec, as train's --data")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--set", dest="sets", action="append", default=[], help="config override, as train's --set")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from icm3d_cli.config import resolve_config
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model import heads
    from icm3d_cli.pipeline.train_data import BlockDataset

    config = resolve_config(args.config, args.sets)
    data = open_dataset(args.data, seed=config.data.synthetic_seed)
    config = config.with_data_classes(data.class_names)
    pool = BlockDataset(data, config, (args.steps + 2) * config.optim.batch_size)
    mine = heads.MeanPool.apply
    native = staticmethod(lambda values, idx: F.embedding_bag(idx, values, mode="mean"))
    print(f"# {args.config} {' '.join(args.sets)}: batches of {config.optim.batch_size} blocks, {args.threads} threads, "
          f"model.norm={config.model.norm}; ms per step")
    for _ in range(args.rounds):
        for name, fn in (("MeanPool backward", mine), ("embedding_bag backward", native)):
            heads.MeanPool.apply = fn
            t = time_steps(config, pool, args.steps)
            compute = t["forward"] + t["loss"] + t["backward"] + t["step"]
            print(f"{name:24s} " + " ".join(f"{k} {v:.0f}" for k, v in t.items()) + f"  | forward to step {compute:.0f}"
                  f"  | cube pool alone {time_pool(config, pool):.0f}", flush=True)
        heads.MeanPool.apply = mine


if __name__ == "__main__":
    main()
