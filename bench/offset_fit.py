"""Can a centroid-head model fit its offsets at all? Offset term only, on a fixed set of blocks (not a test).

    .venv/bin/python bench/offset_fit.py --model runs/X/checkpoints/last \
        --data synthetic:indoor:4:furniture_per_m2=1,clutter=1.5 [--blocks 8] [--steps 200] [--beta 0]

Samples ``--blocks`` augmented training blocks from the first scans of ``--data`` and as many
held-out ones from the same scans (other random blocks), then trains the whole network (training
mode, Adam ``--lr``) on the fixed blocks with the offset term alone (L1, or smooth L1 with
``--beta`` metres, as ``loss.offset_beta``) and prints, every fifth of the steps, the offset loss
and the per-axis correlation of predicted and true offsets on the fitted and on the held-out
blocks (eval mode). High correlation on the fitted blocks but none on the held-out ones means the
network can represent the offsets and the training signal does not generalise; none on either
means it cannot fit them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_model import add_model_data_arguments, training_samplers  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(ap, class_map=False)
    ap.add_argument("--blocks", type=int, default=8, help="fitted blocks (and as many held out)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--beta", type=float, default=0.0, help="smooth-L1 transition in metres (0: L1)")
    args = ap.parse_args()

    import torch

    from icm3d_cli.model.checkpoint import load_model
    from icm3d_cli.model.losses import centroid_losses
    from icm3d_cli.model.neighbours import compute_batch
    from icm3d_cli.model.targets import build_targets

    torch.set_num_threads(1)
    torch.manual_seed(0)
    net, config = load_model(args.model)
    if config.project_head != "centroid":
        raise SystemExit("offset_fit: the model has no centroid project head")
    samplers = training_samplers(args, config, scans=4)
    rng = np.random.default_rng(0)

    def batch(n: int):
        blocks = [samplers[i % len(samplers)].sample(rng) for i in range(n)]
        targets = [build_targets(b.xyz, b.instance, b.semantic, config) for b in blocks]
        feats = torch.from_numpy(np.stack([b.features for b in blocks]))
        return feats, compute_batch([b.xyz for b in blocks], config), targets

    fitted, held = batch(args.blocks), batch(args.blocks)

    def correlation(feats, nb, targets) -> list[float]:
        net.eval()
        with torch.no_grad():
            offset = net(feats, nb).offset
        net.train()
        inside = torch.stack([t.instance > 0 for t in targets])
        p, t = offset[inside].numpy(), torch.stack([t.offset for t in targets])[inside].numpy()
        return [float(np.corrcoef(p[:, a], t[:, a])[0, 1]) for a in range(3)]

    opt = torch.optim.Adam(net.parameters(), args.lr)
    net.train()
    print(f"{args.model}: {args.blocks} fitted and {args.blocks} held-out blocks, beta {args.beta}")
    print("| step | offset loss (fitted) | correlation x / y / z, fitted | held out |")
    print("|---|---|---|---|")
    every = max(1, args.steps // 5)
    for step in range(args.steps + 1):
        loss = centroid_losses(net(fitted[0], fitted[1]), fitted[2], args.beta)[0]
        value = float(loss.detach())
        if step % every == 0:
            fit, out = correlation(*fitted), correlation(*held)
            print(f"| {step} | {value:.3f} | {' / '.join(f'{v:.2f}' for v in fit)} | {' / '.join(f'{v:.2f}' for v in out)} |",
                  flush=True)
        opt.zero_grad()
        loss.backward()
        opt.step()


if __name__ == "__main__":
    main()
