"""Where do a centroid-head model's instances fall apart? Per-instance centre errors (not a test).

    .venv/bin/python bench/centroid_diagnosis.py --model runs/X/checkpoints/last \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007 [--blocks 50] [--json out.json]

For a model with ``model.project_head = "centroid"`` it samples ``--blocks`` training-style blocks
per scan (no augmentation, stuff classes background, as ``diagnose_blocks.py``), runs the network
and, for every ground-truth instance of at least ``min_points`` rows, measures on its own points:

- objectness: the mean sigmoid, and the share of points *lit* (sigmoid >= 0.5^(1/3) ~ 0.79, the
  least that lets a product of three maps reach 0.5);
- the predicted centre (``xyz + offset``) against the instance's centroid: median error per axis
  in cubes and in metres (Euclidean), next to the error of the points themselves (offset 0: what
  the offsets have to beat) and the target box's half-width per axis (cubes; the centre-sampled
  box the maps are trained to light);
- *held*: the share of its points inside the mask of its own centroid cube (product > the mask
  threshold), i.e. what the right candidate cube would give back;
- *within R*: for each ``--radii`` R (metres), the share of its lit points whose predicted centre
  lies within R of the centroid, and the share of the block's *other* lit points (other objects,
  stuff, unlabelled) that do too, per instance point (what a clustering of predicted centres at
  that radius would gain and take in).

It also prints the lit share of stuff and unlabelled points (which objectness should keep out),
and over all instance points the spread (standard deviation) of predicted and true offsets, their
correlation per axis, and the offset loss (L1 summed over x, y, z) against that of offset 0. The
correlation per axis of the true offsets with the offsets to the block's grid centre is what a
predictor that knows nothing but the block's middle reaches (objects mostly lie inside their
block, so the points near one edge tend to have offsets away from it). ``--feature-shift D`` also
reruns each block with its x, y and z input features (block-local coordinates; the neighbourhoods
unchanged) moved by D metres, one at a time, and prints the mean change of the offsets per axis
(rows: the feature moved): how much the offsets respond to where a point is in its block through
the features (a head with ``model.centroid_point_xyz`` also reads the place from the
neighbourhoods, which stay put, so for it this measures the feature path alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_model import add_model_data_arguments  # noqa: E402

LIT = 0.5 ** (1 / 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(ap, class_map=False)
    ap.add_argument("--blocks", type=int, default=50, help="blocks sampled per scan")
    ap.add_argument("--radii", default="0.1,0.2,0.3")
    ap.add_argument("--json", default=None)
    ap.add_argument("--feature-shift", type=float, default=0.0,
                    help="also shift the x, y, z input features (block-local, metres) by this much, one at a time")
    args = ap.parse_args()
    radii = [float(r) for r in args.radii.split(",") if r]

    import torch

    from icm3d_cli.data.blocks import NO_AUGMENT, BlockSampler
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model.decode import DecodeSettings
    from icm3d_cli.model.grid import cube_index
    from icm3d_cli.model.neighbours import compute_neighbourhoods
    from icm3d_cli.model.targets import build_targets
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.train_data import training_scan

    torch.set_num_threads(1)
    model = open_model(args.model)
    if model.config.project_head != "centroid":
        raise SystemExit("centroid_diagnosis: the model has no centroid project head")
    data = open_dataset(args.data, seed=args.synthetic_seed)
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    settings = DecodeSettings.from_config(model.config)
    target_config = dataclasses.replace(model.config, target_min_rows=0)
    ns = model.config.num_cubes
    per: dict[str, list] = {"objectness": [], "lit": [], "err_cubes": [], "err_m": [], "err_m_zero": [], "half": [], "held": [],
                            "within": [], "taken": []}
    background = {"stuff": [], "unlabelled": []}
    response: list[np.ndarray] = []  # per block (3, 3): mean |change of offset| per shifted feature, per axis
    offsets: list[np.ndarray] = []  # (n, 9): predicted, true and block-centre offset of instance points
    rng = np.random.default_rng(0)
    for ref in data.scenes_in(rooms):
        scan = training_scan(ref.load(), data.stuff, False)
        sampler = BlockSampler(scan, model.blocks, NO_AUGMENT)
        for _ in range(args.blocks):
            block = sampler.sample(rng)
            nb = compute_neighbourhoods(block.xyz, model.config)
            with torch.inference_mode():
                out = model.network(torch.from_numpy(block.features)[None], nb)
            inside = block.instance > 0
            if args.feature_shift > 0 and inside.any():
                rows = []
                for ax in range(3):  # features 0..2 are the block-local x, y, z
                    moved = block.features.copy()
                    moved[:, ax] += args.feature_shift
                    with torch.inference_mode():
                        shifted = model.network(torch.from_numpy(moved)[None], nb).offset[0].float().numpy()
                    rows.append(np.abs(shifted - out.offset[0].float().numpy())[inside].mean(axis=0))
                response.append(np.stack(rows))
            obj = torch.sigmoid(out.objectness[0, :, 0].float()).numpy()
            centre = block.xyz + out.offset[0].float().numpy()
            proj = torch.sigmoid(out.proj_logits[0].float()).numpy()  # (N, 3, Ns)
            grid_min, cube_size = nb.grid_min[0].numpy(), nb.cube_size[0].numpy()
            target = build_targets(block.xyz, block.instance, block.semantic, target_config)
            lit = obj >= LIT
            grid_centre = grid_min + ns * cube_size / 2
            offsets.append(np.concatenate([centre[inside] - block.xyz[inside], target.offset.numpy()[inside],
                                           grid_centre - block.xyz[inside]], axis=1))
            for kind, rows in (("stuff", (block.instance <= 0) & (block.semantic >= 0)),
                               ("unlabelled", (block.instance <= 0) & (block.semantic < 0))):
                if rows.any():
                    background[kind].append(float(lit[rows].mean()))
            for k, iid in enumerate(target.instance_ids):
                own = block.instance == iid
                if own.sum() < settings.min_points:
                    continue
                centroid = target.centroid[k]
                per["objectness"].append(float(obj[own].mean()))
                per["lit"].append(float(lit[own].mean()))
                per["err_cubes"].append(np.median(np.abs(centre[own] - centroid) / cube_size, axis=0))
                per["err_m"].append(float(np.median(np.linalg.norm(centre[own] - centroid, axis=1))))
                per["err_m_zero"].append(float(np.median(np.linalg.norm(block.xyz[own] - centroid, axis=1))))
                per["half"].append((target.cube_hi[k] - target.cube_lo[k] + 1) / 2)
                c = cube_index(centroid[None], grid_min, cube_size, ns)[0]
                held = proj[own, 0, c[0]] * proj[own, 1, c[1]] * proj[own, 2, c[2]] > settings.mask_threshold
                per["held"].append(float(held.mean()))
                dist = np.linalg.norm(centre - centroid, axis=1)
                own_lit, other_lit = own & lit, ~own & lit
                per["within"].append([float((dist[own_lit] <= r).sum() / own.sum()) for r in radii])
                per["taken"].append([float((dist[other_lit] <= r).sum() / own.sum()) for r in radii])
    pairs = np.concatenate(offsets)
    summary = {
        "instances": len(per["held"]),
        "offset_correlation_xyz": [float(np.corrcoef(pairs[:, i], pairs[:, 3 + i])[0, 1]) for i in range(3)],
        "offset_correlation_block_centre_xyz": [float(np.corrcoef(pairs[:, 6 + i], pairs[:, 3 + i])[0, 1]) for i in range(3)],
        "offset_std_predicted_xyz": pairs[:, :3].std(axis=0).tolist(),
        "offset_std_true_xyz": pairs[:, 3:6].std(axis=0).tolist(),
        "offset_l1": float(np.abs(pairs[:, :3] - pairs[:, 3:6]).sum(1).mean()),
        "offset_l1_offset_zero": float(np.abs(pairs[:, 3:6]).sum(1).mean()),
        "objectness_mean": float(np.mean(per["objectness"])),
        "lit_share_median": float(np.median(per["lit"])),
        "centre_error_cubes_median_xyz": np.median(per["err_cubes"], axis=0).tolist(),
        "centre_error_m_median": float(np.median(per["err_m"])),
        "centre_error_m_median_offset_zero": float(np.median(per["err_m_zero"])),
        "target_half_cubes_median_xyz": np.median(per["half"], axis=0).tolist(),
        "held_by_centroid_cube_median": float(np.median(per["held"])),
        "held_by_centroid_cube_mean": float(np.mean(per["held"])),
        "within_radius_median": dict(zip(map(str, radii), np.median(per["within"], axis=0).tolist())),
        "others_within_radius_median": dict(zip(map(str, radii), np.median(per["taken"], axis=0).tolist())),
        **({"offset_response_to_feature_shift": np.mean(response, axis=0).tolist()} if response else {}),
        "background_lit_share_mean": {k: float(np.mean(v)) if v else None for k, v in background.items()},
    }
    print(f"{args.model} on {args.data} {args.rooms}: {summary['instances']} instances")
    for key, value in summary.items():
        print(f"{key}: {value}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"model": args.model, "data": args.data, "rooms": rooms, "blocks_per_scan": args.blocks, **summary},
                      f, indent=1)


if __name__ == "__main__":
    main()
