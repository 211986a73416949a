"""Can the instance heads fit one real training block, or a few? (capacity vs. generalisation)

    .venv/bin/python bench/fit_one_block.py -c configs/scannet-dev.toml --data scannet:../shared/data/scannet50k \
        --init models/indoor-synthetic --steps 300

Takes the first training samples (as ``icm3d train`` draws them with that config) holding at least
``--min-instances`` instances: ``--blocks K`` of them (default 1). Runs ``--steps`` Adam steps on
those blocks alone (batches of ``--batch`` taken in turn), printing the loss terms, the mean
predicted score at the positive cubes against the best negative (first batch), and, every 100
steps, the share of the blocks' instances that decoding finds at IoU >= 0.5 (for one block: the
best IoU of each). A block that is fitted in a few hundred steps while whole scans are not says
the heads have the capacity and the limit is learning across blocks, not the formulation; the
number of blocks that can still be fitted shows how fast that changes. With several batches and
BatchNorm, decoding also runs with each batch's own statistics and with exact averages over the
blocks (``--set model.norm=block`` makes the three the same, so only one is reported). The
share is also given among the instances of at least ``--large-rows`` rows. Blocks and truths are
chosen with every instance counted, so a run with ``--set model.target_min_rows=R`` (slivers
left out of the training targets) fits the same blocks and is scored on the same instances.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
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


def precise_batch_norm(model, batches):
    """``model`` (a training-mode copy) with every BatchNorm's running statistics replaced by the
    plain average over ``batches`` (momentum None), then in eval mode."""
    import torch

    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    with torch.no_grad():
        for features, nb, _ in batches:
            model(features, nb)
    return model.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--config", type=Path, required=True)
    parser.add_argument("--data", required=True, help="dataset spec, as train's --data")
    parser.add_argument("--init", default="", help="model folder to start from (else fresh weights)")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--min-instances", type=int, default=4)
    parser.add_argument("--blocks", type=int, default=1, help="how many blocks to fit together")
    parser.add_argument("--batch", type=int, default=4, help="blocks per step (at most --blocks)")
    parser.add_argument("--large-rows", type=int, default=100,
                        help="also report the share found among instances of at least this many rows")
    parser.add_argument("--set", dest="sets", action="append", default=[], help="config override, as train's --set")
    args = parser.parse_args()

    import torch

    from icm3d_cli.config import resolve_config
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model.decode import DecodeSettings, decode_block
    from icm3d_cli.model.losses import compute_losses
    from icm3d_cli.model.network import build_network, infer, predict
    from icm3d_cli.pipeline.init_weights import init_from_model
    from icm3d_cli.pipeline.train_data import BlockDataset, collate

    config = resolve_config(args.config, args.sets)
    data = open_dataset(args.data, seed=config.data.synthetic_seed)
    config = config.with_data_classes(data.class_names)
    torch.manual_seed(config.run.seed)
    net = build_network(config.model)
    if args.init:
        print(init_from_model(net, list(config.model.class_names), args.init, (), config.model.feature_names).describe(args.init))
    # blocks and truths are chosen with every instance a target, whatever model.target_min_rows
    # leaves out of the training targets, so runs with and without it fit the same blocks
    full = dataclasses.replace(config, model=dataclasses.replace(config.model, target_min_rows=0))
    pool, truth_pool = BlockDataset(data, config, 5000), BlockDataset(data, full, 5000)
    samples, truths = [], []
    for i in range(len(pool)):
        if len(samples) == args.blocks:
            break
        truth = truth_pool[i].targets
        if truth.num_instances >= args.min_instances:
            samples.append(pool[i])
            truths.append(truth)
    if len(samples) < args.blocks:
        raise SystemExit(f"only {len(samples)} blocks with {args.min_instances} instances among the first {len(pool)} samples")
    batch = min(args.batch, args.blocks)
    batches = [collate(samples[i:i + batch]) for i in range(0, len(samples), batch)]
    counts = [t.num_instances for t in truths]
    sizes = np.array([int((t.instance == k).sum()) for t in truths for k in t.instance_ids])
    large = sizes >= args.large_rows
    print(f"{len(samples)} blocks: {sum(counts)} instances ({int(large.sum())} of at least {args.large_rows} rows), "
          f"{sum(int(t.score.sum()) for t in truths)} positive cubes, {len(samples[0].features)} rows each; "
          f"training targets: {sum(s.targets.num_instances for s in samples)} instances")
    settings = DecodeSettings.from_config(config.model)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)

    def found_share(batch_norm: str) -> tuple[int, list[float]]:
        """Decoded instances at IoU >= 0.5 with BatchNorm's running statistics (``eval``, as
        inference runs), with each batch's own (``batch``, as the training loss sees them) or with
        exact averages over the blocks (``precise``)."""
        model = net.eval() if batch_norm == "eval" else copy.deepcopy(net).train()  # a copy: keep the running stats
        if batch_norm == "precise":
            model = precise_batch_norm(model, batches)
        ious = []
        for j, (features, nb, _) in enumerate(batches):
            with torch.no_grad():
                pred = predict(model(features, nb)) if batch_norm == "batch" else infer(model, features, nb)
            for b, t in enumerate(truths[j * batch:(j + 1) * batch]):
                ious += best_ious(decode_block(pred.select(b), settings), t.instance.numpy(), t.instance_ids)
        return sum(i >= 0.5 for i in ious), ious

    def report(step: int) -> None:
        found, ious = found_share("eval")
        detail = f", best IoU per instance {ious}" if len(samples) == 1 else ""
        hits = np.array(ious) >= 0.5
        line = (f"step {step}: {found} of {len(ious)} instances found at IoU 0.5 ({100 * found / len(ious):.1f} %; "
                f"of at least {args.large_rows} rows {100 * hits[large].mean() if large.any() else 0.0:.1f} %){detail}")
        if len(batches) > 1 and config.model.norm == "batch":  # per-block norm: the three are the same
            in_batch, _ = found_share("batch")
            precise, _ = found_share("precise")
            line += (f"; with each batch's own BatchNorm statistics {in_batch} ({100 * in_batch / len(ious):.1f} %)"
                     f"; with exact averages over these blocks {precise} ({100 * precise / len(ious):.1f} %)")
        print(line, flush=True)

    report(0)
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        net.train()
        features, nb, targets = batches[(step - 1) % len(batches)]
        out = net(features, nb)
        terms = compute_losses(out, targets, config.loss)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        if step % 25 == 0:
            p = torch.sigmoid(out.score_logits[0].detach().float())
            pos = targets[0].score > 0
            losses = " ".join(f"{k} {float(v.detach()):.3f}" for k, v in terms.items())
            print(f"{step:4d} {losses}  score: positive mean {float(p[pos].mean()):.2f}, best negative "
                  f"{float(p[~pos].max()):.2f}  ({time.perf_counter() - start:.0f} s)", flush=True)
        if step % 100 == 0 or step == args.steps:
            report(step)

if __name__ == "__main__":
    main()
