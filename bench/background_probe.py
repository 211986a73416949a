"""Which surfaces a model's project head would put into a mask, and what in a block's colours
makes it (not a test).

    .venv/bin/python bench/background_probe.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007 [--colours grey]
    .venv/bin/python bench/background_probe.py --model models/indoor-synthetic \
        --data synthetic:indoor:4 --synthetic-seed 9000 --colours dark

Draws ``--blocks`` training-style blocks of the dataset (training's block sampling with no
augmentation, on the model's own block settings and features), runs the model as inference does, and
prints for the rows of instances the share whose highest cube per axis lies in the instance's
target range (and the mean output on that range); for every other row (walls, floors,
unlabelled: the training targets' background), the share that is *lit*: above the mask
threshold 0.5 at some cube on all three axes, so that a candidate cube's mask could take it.
A well-behaved model lights almost none of them. ``--colours`` changes the blocks' rgb features
first (nothing else): ``grey`` (every point 0.74), ``block-mean`` (each block one colour),
``dark`` (x 0.45, real walls' brightness against the synthetic ones'), ``shading`` (times a
smooth random brightness field, ``data.blocks.random_shading`` with ``--spread``), or
``dark+shading``. A surface lit with its own colours and unlit in grey is one the model tells by
colour.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_model import add_model_data_arguments  # noqa: E402

COLOURS = ("own", "grey", "block-mean", "dark", "shading", "dark+shading")


def recolour(rgb: np.ndarray, xyz: np.ndarray, mode: str, spread: float, rng: np.random.Generator) -> np.ndarray:
    """A block's rgb features ``(N, 3)`` in [0, 1] changed as ``--colours`` says."""
    from icm3d_cli.data.blocks import random_shading

    out = rgb.copy()
    if mode == "grey":
        out[:] = 0.74
    if mode == "block-mean":
        out[:] = rgb.mean(axis=0)
    if "dark" in mode:
        out = out * 0.45
    if "shading" in mode:
        out = out * random_shading(xyz, spread, rng)
    return np.clip(out, 0, 1).astype(np.float32)


def altered(load, keep: int, jitter: float, degrees: float):
    """A scan loader that keeps ``keep`` random points of the scan (0 or fewer points: all),
    adds Gaussian noise of sigma ``jitter`` to their coordinates and turns it by ``degrees``
    about z."""
    def load_altered():
        scan = load()
        rng = np.random.default_rng(0)
        if keep and scan.num_points > keep:
            scan = scan.subset(np.sort(rng.choice(scan.num_points, keep, replace=False)))
        if jitter:
            scan = dataclasses.replace(scan, xyz=(scan.xyz + rng.normal(0, jitter, scan.xyz.shape)).astype(scan.xyz.dtype))
        if degrees:
            t = np.radians(degrees)
            turn = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
            scan = dataclasses.replace(scan, xyz=(scan.xyz.astype(np.float64) @ turn.T).astype(scan.xyz.dtype))
        return scan
    return load_altered


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(parser, class_map=False)
    parser.add_argument("--blocks", type=int, default=60)
    parser.add_argument("--colours", choices=COLOURS, default="own")
    parser.add_argument("--spread", type=float, default=0.5, help="log-gain spread of --colours shading")
    parser.add_argument("--jitter", type=float, default=0.0, help="first add Gaussian noise of this sigma (m) to every point")
    parser.add_argument("--rotate", type=float, default=0.0, help="first turn every scan by this many degrees about z")
    parser.add_argument("--keep-points", type=int, default=0,
                        help="first keep this many random points of every scan (0: all), e.g. 50000 as the ScanNet scans here")
    args = parser.parse_args()

    import torch

    from icm3d_cli.config import resolve_config
    from icm3d_cli.data.blocks import NO_AUGMENT
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model.network import infer
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.train_data import BlockDataset

    model = open_model(args.model)
    if model.config.paradigm != "project":
        raise SystemExit("the probe reads the project head's outputs; this model has none")
    if "r" not in model.config.feature_names and args.colours != "own":
        raise SystemExit("this model takes no colours")
    # the model's own block settings (as segment uses them), training's sampling with no augmentation
    config = dataclasses.replace(resolve_config(None, []), model=model.config, blocks=model.blocks, augment=NO_AUGMENT)
    data = open_dataset(args.data, seed=args.synthetic_seed)
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    if rooms:
        data = dataclasses.replace(data, scenes=data.scenes_in(rooms))
    if args.keep_points or args.jitter or args.rotate:
        data = dataclasses.replace(data, scenes=tuple(
            dataclasses.replace(ref, load=altered(ref.load, args.keep_points, args.jitter, args.rotate))
            for ref in data.scenes))
    samples = BlockDataset(data, config, args.blocks)
    rgb_at = list(model.config.feature_names).index("r") if "r" in model.config.feature_names else None
    rng = np.random.default_rng(0)
    hit, on_range, rows = np.zeros(3), [], 0
    lit, count = Counter(), Counter()
    for i in range(args.blocks):
        sample = samples[i]
        features = sample.features.numpy().copy()
        if rgb_at is not None and args.colours != "own":
            features[:, rgb_at:rgb_at + 3] = recolour(features[:, rgb_at:rgb_at + 3], features[:, :3], args.colours,
                                                      args.spread, rng)
        with torch.no_grad():
            pred = infer(model.network, torch.from_numpy(features)[None], sample.neighbourhoods)
        proj = pred.proj[0].float().numpy()  # (N, 3, Ns)
        target = sample.targets.proj.numpy()
        inst = sample.targets.instance.numpy() > 0
        if inst.any():
            best = proj[inst].argmax(axis=-1)
            hit += np.take_along_axis(target[inst], best[..., None], -1)[..., 0].sum(axis=0)
            on_range.append((proj[inst] * target[inst]).sum(-1) / np.maximum(target[inst].sum(-1), 1))
            rows += int(inst.sum())
        semantic = sample.targets.semantic.numpy()
        lit_rows = (proj.max(axis=-1) > 0.5).all(axis=1)
        for c in np.unique(semantic[~inst]):
            sel = ~inst & (semantic == c)
            name = "unlabelled" if c < 0 else data.class_names[c]
            count[name] += int(sel.sum())
            lit[name] += int(lit_rows[sel].sum())

    print(f"# {args.model} on {args.data} {args.rooms} ({args.blocks} blocks, colours {args.colours}"
          + (f", spread {args.spread}" if "shading" in args.colours else "") + ")")
    if rows:
        print(f"instance rows: {rows}; highest cube in the target range x/y/z "
              + " / ".join(f"{v:.3f}" for v in hit / rows) + "; mean output on the range "
              + " / ".join(f"{v:.3f}" for v in np.concatenate(on_range).mean(axis=0)))
    background = sum(count.values())
    if background:
        print(f"background rows: {background}; lit {sum(lit.values()) / background:.3f} ("
              + ", ".join(f"{k} {lit[k] / count[k]:.3f} of {count[k]}" for k in sorted(count)) + ")")


if __name__ == "__main__":
    main()
