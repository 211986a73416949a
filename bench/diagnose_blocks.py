"""Which head limits a model? Block-level recall with oracle parts swapped in (not a test).

    .venv/bin/python bench/diagnose_blocks.py --model models/indoor-synthetic \
        --data synthetic:indoor:2 --synthetic-seed 9000 [--blocks 25] [--json out.json]
    .venv/bin/python bench/diagnose_blocks.py --model models/scannet-dev \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007

From every scan it samples ``--blocks`` training-style blocks (no augmentation; stuff classes are
background, as in training), runs the network, builds the ground-truth targets of the block and
decodes four variants with the model's decode settings:

- ``predicted``: the network's outputs (what segment decodes, block by block);
- ``oracle scores``: the cube scores replaced by the targets (the right cubes, predicted masks);
- ``oracle masks``: the project maps replaced by the targets (predicted scores, perfect masks);
- ``oracle both``: both replaced (a check of targets + decoder: should be close to 1).

With ``--mask-thresholds`` the oracle-scores variant is also decoded at those mask thresholds.
For each it prints recall (ground-truth instances of at least ``min_points`` points matched by a
decoded instance at IoU >= 0.5) and precision (decoded instances that match one), plus the
per-point semantic accuracy, the mean predicted score at positive cubes against the mean of
the 20 highest negative cubes, for the predicted and oracle-scores variants the median coverage
and purity of each truth's best-IoU decoded instance (fragments: low coverage; blobs: low
purity), per axis how many of a row's ``Ns`` project columns exceed the mask threshold
(mean and median over rows: a point lights one to a few columns where its instance's centroid
lies, none if it has no instance), per axis the mean projection value (the maximum over the
instance's positive columns) of an instance's own points and of the block's other points, and
the same peak on the weakest of the three axes (a bound on any of the instance's masks at a row)
for its own rows, other objects' rows, stuff rows and unlabelled rows. A low ``oracle scores`` recall says the category (mask) branch
limits the model; a low ``oracle masks`` recall says the cube score head does. The predicted and
oracle-scores recalls are also split by the instance's size in the block (``--size-bins``, rows
of the block). Every instance is a truth, whatever ``model.target_min_rows`` left out in training.
``--drop stuff+unlabelled`` (or ``stuff``, ``unlabelled``, ``planes``) takes those points out of
every scan before blocks are sampled (an oracle of the input, as ``clean_input_eval.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

VARIANTS = ("predicted", "oracle scores", "oracle masks", "oracle both")


def match(truth: list[np.ndarray], decoded: list[np.ndarray], iou: float = 0.5) -> tuple[np.ndarray, int, np.ndarray]:
    """``(hit (T,) bool: truth t matched, matched decoded count, fit (T, 2))`` at IoU >= ``iou``;
    each decoded instance matches at most one truth (its best), index arrays of one block.
    ``fit[t]``: coverage (share of truth t in it) and purity (share of it that is truth t) of
    truth t's best-IoU decoded instance (0, 0 without one)."""
    if not truth or not decoded:
        return np.zeros(len(truth), bool), 0, np.zeros((len(truth), 2))
    n = int(max(max(t.max() for t in truth), max(d.max() for d in decoded))) + 1
    t = np.zeros((len(truth), n), bool)
    d = np.zeros((len(decoded), n), bool)
    for i, idx in enumerate(truth):
        t[i, idx] = True
    for j, idx in enumerate(decoded):
        d[j, idx] = True
    inter = t.astype(np.int32) @ d.T.astype(np.int32)
    union = t.sum(1)[:, None] + d.sum(1)[None, :] - inter
    ious = inter / np.maximum(union, 1)
    best = ious.argmax(axis=1)
    rows = np.arange(len(truth))
    hit = ious[rows, best] >= iou
    shared = inter[rows, best]
    fit = np.stack([shared / t.sum(1), shared / np.maximum(d.sum(1)[best], 1)], axis=1)
    return hit, len(set(best[hit].tolist())), fit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--synthetic-seed", type=int, default=9000)
    ap.add_argument("--rooms", default="")
    ap.add_argument("--blocks", type=int, default=25, help="blocks sampled per scan")
    ap.add_argument("--mask-thresholds", default="", help="e.g. 0.3,0.15: oracle-scores recall at these too")
    ap.add_argument("--size-bins", default="50,200,500,1000",
                    help="recall by instance size: bin edges in rows of the block")
    ap.add_argument("--drop", default="", help="'+'-joined kinds of ground-truth points (stuff, unlabelled, planes) "
                    "taken out of every scan before its blocks are sampled, as bench/clean_input_eval.py does")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    thresholds = [float(t) for t in args.mask_thresholds.split(",") if t]
    edges = [0] + [int(e) for e in args.size_bins.split(",") if e]

    import torch

    from icm3d_cli.data.blocks import NO_AUGMENT, BlockSampler
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.model.decode import DecodeSettings, decode_block
    from icm3d_cli.model.neighbours import compute_neighbourhoods
    from icm3d_cli.model.network import infer
    from icm3d_cli.model.targets import build_targets
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.train_data import training_scan

    from clean_input_eval import KINDS, dropped_points

    drop, kinds = {k for k in args.drop.split("+") if k}, [k for k in KINDS if k != "predicted"]  # no first pass here
    if drop - set(kinds):
        ap.error(f"--drop: unknown kind {sorted(drop - set(kinds))[0]!r} (kinds: {', '.join(kinds)})")

    torch.set_num_threads(1)
    model = open_model(args.model)
    if model.config.paradigm != "project":
        raise SystemExit("diagnose_blocks: only project-paradigm models have project maps to swap")
    data = open_dataset(args.data, seed=args.synthetic_seed)
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    stuff_ids = [i for i, c in enumerate(data.class_names) if c in data.stuff]
    settings = DecodeSettings.from_config(model.config)
    # every instance is a truth here, whatever the model's training targets dropped
    target_config = dataclasses.replace(model.config, target_min_rows=0)
    names = list(VARIANTS) + [f"oracle scores, mask > {t:g}" for t in thresholds]
    counts = {v: np.zeros(4, np.int64) for v in names}
    by_size = {v: np.zeros((len(edges), 2), np.int64) for v in ("predicted", "oracle scores")}  # truths, matched
    fits: dict[str, list[np.ndarray]] = {v: [] for v in ("predicted", "oracle scores")}
    lit_columns: list[np.ndarray] = []  # per block row: columns above the mask threshold, per axis
    bound: dict[str, list[float]] = {"own": [], "other objects": [], "stuff": [], "unlabelled": []}
    axis_inside, axis_outside = [], []  # truths, matched truths, decoded, matched decoded
    sem_hits = sem_total = 0
    pos_scores, top_neg_scores = [], []
    rng = np.random.default_rng(0)
    for ref in data.scenes_in(rooms):
        raw = ref.load()
        if drop:
            raw = raw.subset(~dropped_points(raw, drop, stuff_ids))
        scan = training_scan(raw, data.stuff, False)
        sampler = BlockSampler(scan, model.blocks, NO_AUGMENT)
        for _ in range(args.blocks):
            block = sampler.sample(rng)
            nb = compute_neighbourhoods(block.xyz, model.config)
            pred = infer(model.network, torch.from_numpy(block.features)[None], nb).select(0)
            target = build_targets(block.xyz, block.instance, block.semantic, target_config)
            truth = [np.flatnonzero(block.instance == i) for i in target.instance_ids]
            truth = [t for t in truth if len(t) >= settings.min_points]
            score = pred.cube_score.numpy()
            positive = target.score.numpy() > 0.5
            if positive.any():
                pos_scores.append(float(score[positive].mean()))
            top_neg_scores.append(float(np.sort(score[~positive])[-20:].mean()))
            labelled = block.semantic >= 0
            sem_hits += int((pred.sem_prob.argmax(-1).numpy()[labelled] == block.semantic[labelled]).sum())
            sem_total += int(labelled.sum())
            variants = {
                "predicted": pred,
                "oracle scores": dataclasses.replace(pred, cube_score=target.score.float()),
                "oracle masks": dataclasses.replace(pred, proj=target.proj.float()),
                "oracle both": dataclasses.replace(pred, cube_score=target.score.float(), proj=target.proj.float()),
            }
            proj = pred.proj.numpy()  # (N, 3, Ns)
            lit_columns.append((proj > settings.mask_threshold).sum(axis=2))
            for k, iid in enumerate(target.instance_ids):
                inside = block.instance == iid
                if inside.sum() < settings.min_points or inside.all():
                    continue
                peak = np.stack([proj[:, ax, target.cube_lo[k][ax] : target.cube_hi[k][ax] + 1].max(axis=1) for ax in range(3)])
                axis_inside.append(peak[:, inside].mean(axis=1))
                axis_outside.append(peak[:, ~inside].mean(axis=1))
                weakest = peak.min(axis=0)  # no mask of the instance's cubes can exceed it at a row
                rows_of = {"own": inside, "other objects": (block.instance > 0) & ~inside,
                           "stuff": (block.instance <= 0) & (block.semantic >= 0),
                           "unlabelled": (block.instance <= 0) & (block.semantic < 0)}
                for key, rows in rows_of.items():
                    if rows.any():
                        bound[key].append(float(weakest[rows].mean()))
            runs = [(name, variant, settings) for name, variant in variants.items()]
            runs += [(f"oracle scores, mask > {t:g}", variants["oracle scores"], dataclasses.replace(settings, mask_threshold=t))
                     for t in thresholds]
            for name, variant, decode_settings in runs:
                decoded = [i.points for i in decode_block(variant, decode_settings, model.config.num_cubes)]
                hit, hit_decoded, fit = match(truth, decoded)
                counts[name] += (len(truth), int(hit.sum()), len(decoded), hit_decoded)
                if name in by_size:
                    fits[name].append(fit)
                    size_bin = np.searchsorted(edges, [len(t) for t in truth], side="right") - 1
                    np.add.at(by_size[name], (size_bin, 0), 1)
                    np.add.at(by_size[name], (size_bin, 1), hit.astype(np.int64))
    rows = {}
    print(f"{args.model} on {args.data} {args.rooms}: {counts['predicted'][0]} ground-truth instances")
    print("| variant | recall @0.5 | precision @0.5 | decoded |")
    print("|---|---|---|---|")
    for name, (t, ht, d, hd) in counts.items():
        rows[name] = {"truths": int(t), "recall": ht / max(t, 1), "decoded": int(d), "precision": hd / max(d, 1)}
        print(f"| {name} | {100 * rows[name]['recall']:.1f} | {100 * rows[name]['precision']:.1f} | {d} |")
    labels = [f"{lo}-{hi - 1}" for lo, hi in zip(edges, edges[1:])] + [f"{edges[-1]}+"]
    print("| rows in block | truths | predicted recall @0.5 | oracle-scores recall @0.5 |")
    print("|---|---|---|---|")
    sizes = {}
    for i, label in enumerate(labels):
        t, hp = by_size["predicted"][i]
        ho = by_size["oracle scores"][i][1]
        sizes[label] = {"truths": int(t), "predicted_recall": hp / max(t, 1), "oracle_scores_recall": ho / max(t, 1)}
        print(f"| {label} | {t} | {100 * hp / max(t, 1):.1f} | {100 * ho / max(t, 1):.1f} |")
    fit_medians = {name: np.median(np.concatenate(f), axis=0).tolist() if f else [0.0, 0.0] for name, f in fits.items()}
    for name, (coverage, purity) in fit_medians.items():
        print(f"{name}: each truth's best-IoU decoded instance (median) covers {coverage:.2f} of it, purity {purity:.2f}")
    extra = {"recall_by_rows": sizes, "best_match_coverage_purity": fit_medians, "semantic_accuracy": sem_hits / max(sem_total, 1), "score_at_positive_cubes": float(np.mean(pos_scores)),
             "score_top20_negative_cubes": float(np.mean(top_neg_scores)),
             "lit_columns_mean_xyz": np.concatenate(lit_columns).mean(axis=0).tolist(),
             "lit_columns_median_xyz": np.median(np.concatenate(lit_columns), axis=0).tolist(),
             "weakest_axis_peak": {k: float(np.mean(v)) if v else None for k, v in bound.items()},
             "projection_inside_xyz": np.mean(axis_inside, axis=0).tolist(),
             "projection_outside_xyz": np.mean(axis_outside, axis=0).tolist()}
    print("semantic accuracy {:.1f} %, mean score at positive cubes {:.2f}, top-20 negative cubes {:.2f}".format(
        100 * extra["semantic_accuracy"], extra["score_at_positive_cubes"], extra["score_top20_negative_cubes"]))
    print("projection at the instance's positive columns, x y z: own points {}, other points {}".format(
        " ".join(f"{v:.2f}" for v in extra["projection_inside_xyz"]), " ".join(f"{v:.2f}" for v in extra["projection_outside_xyz"])))
    print("weakest axis's projection at the instance's positive columns (mean per instance): " + ", ".join(
        f"{k} {v:.2f}" for k, v in extra["weakest_axis_peak"].items() if v is not None))
    print("columns above the mask threshold per row, of {}, x y z: mean {}, median {}".format(
        model.config.num_cubes, " ".join(f"{v:.1f}" for v in extra["lit_columns_mean_xyz"]),
        " ".join(f"{v:.0f}" for v in extra["lit_columns_median_xyz"])))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"model": args.model, "data": args.data, "rooms": rooms, "blocks_per_scan": args.blocks,
                       "variants": rows, **extra}, f, indent=1)


if __name__ == "__main__":
    main()
