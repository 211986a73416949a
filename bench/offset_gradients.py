"""Which loss terms move a centroid-head model's offsets, and which way? (not a test)

    .venv/bin/python bench/offset_gradients.py --model runs/synth-centroid-Q/checkpoints/last \
        --data synthetic:indoor:4:furniture_per_m2=1,clutter=1.5 [--scans 4] [--blocks 2]

On one training batch (``--blocks`` augmented training blocks from each of the first ``--scans``
scans, the network in training mode) it backpropagates each loss term on its own and prints, for
the offsets of instance points, the gradient's norm per axis and the cosine between the negative
gradient and the direction that reduces the offset error (1: the term pulls every offset straight
to its target; 0: no help). With ``model.centroid_detach_offset`` only the offset term reaches them.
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
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--blocks", type=int, default=2, help="blocks per scan")
    args = ap.parse_args()

    import torch
    import torch.nn.functional as F

    from icm3d_cli.model.checkpoint import load_model
    from icm3d_cli.model.losses import compute_losses
    from icm3d_cli.model.neighbours import compute_batch
    from icm3d_cli.model.targets import build_targets

    torch.set_num_threads(1)
    torch.manual_seed(0)
    net, config = load_model(args.model)
    if config.project_head != "centroid":
        raise SystemExit("offset_gradients: the model has no centroid project head")
    net.train()
    rng = np.random.default_rng(0)
    blocks = [sampler.sample(rng) for sampler in training_samplers(args, config, args.scans) for _ in range(args.blocks)]
    nb = compute_batch([b.xyz for b in blocks], config)
    targets = [build_targets(b.xyz, b.instance, b.semantic, config) for b in blocks]
    out = net(torch.from_numpy(np.stack([b.features for b in blocks])), nb)
    out.offset.retain_grad()
    terms = compute_losses(out, targets)
    inside = torch.stack([t.instance > 0 for t in targets])
    error = (out.offset - torch.stack([t.offset for t in targets])).detach()[inside]
    print(f"{args.model}: {len(blocks)} blocks, {int(inside.sum())} instance points; "
          + ", ".join(f"{k} {float(v):.3f}" for k, v in terms.items()))
    print("| term | gradient norm x / y / z | cos(-gradient, -error) x / y / z |")
    print("|---|---|---|")
    for name in [k for k in terms if k != "total"]:
        out.offset.grad = None
        terms[name].backward(retain_graph=True)
        if out.offset.grad is None or float(out.offset.grad.abs().sum()) == 0.0:
            print(f"| {name} | 0 | - |")
            continue
        g = out.offset.grad[inside]
        cos = [float(F.cosine_similarity(-g[:, i], -error[:, i], dim=0)) for i in range(3)]
        print(f"| {name} | {' / '.join(f'{v:.4f}' for v in g.norm(dim=0).tolist())} | {' / '.join(f'{v:.2f}' for v in cos)} |")


if __name__ == "__main__":
    main()
