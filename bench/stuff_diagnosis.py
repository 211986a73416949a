"""Where a model's instances go wrong on whole scans: walls, floors and unlabelled points (not a test).

    .venv/bin/python bench/stuff_diagnosis.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007 --map scannet20 [--rgb-gain 1.4]

Segments every scan as ``segment`` does and prints:

- per stuff class of the dataset (wall, floor, ...): the share of its points the model calls that
  class, the classes it calls them most, the share it puts into an instance, and its points' mean
  colour (r, g, b averaged, 0-1, after ``--rgb-gain``) and how much the brightness varies within
  one instance of the class (standard deviation over mean, averaged over instances of 200 points
  or more: uneven lighting);
- of all points in predicted instances: the share that are ground-truth stuff, and unlabelled;
- class-agnostic AP50 / AP25 / mCov / mPrec / mRec as ``evaluate`` computes them, for the
  predictions as they are and with oracle clean-ups of the predicted instances: ground-truth
  stuff points taken out; stuff and unlabelled points taken out; and the points the model
  itself calls stuff taken out (what a decoder could do without ground truth).

A large gain from the oracle rows says that the instances swallow walls and floors (or clutter)
rather than split objects wrongly. ``--rgb-gain`` multiplies the scans' colours first (real scans
are darker than the synthetic rooms); ``--merge-overlap`` sets segment's block-merging threshold.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_model import MAPS, add_model_data_arguments  # noqa: E402

from icm3d_cli.data.datasets import open_dataset  # noqa: E402
from icm3d_cli.metrics.evaluate import evaluate  # noqa: E402
from icm3d_cli.metrics.inputs import EvalScan  # noqa: E402
from icm3d_cli.pipeline.evaluate import class_lut  # noqa: E402
from icm3d_cli.pipeline.models import open_model  # noqa: E402
from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan  # noqa: E402

MODEL_STUFF = ("wall", "floor", "ceiling")
VARIANTS = ("as predicted", "GT stuff out (oracle)", "GT stuff + unlabelled out (oracle)", "predicted stuff out")


def brightness_spreads(rgb: np.ndarray, instance: np.ndarray, min_points: int = 200) -> list[float]:
    """Per instance (id > 0) of at least ``min_points`` points: the standard deviation of its points'
    brightness (r, g, b averaged) over its mean."""
    lum = rgb.astype(np.float64).mean(axis=1)
    out = []
    for k in np.unique(instance[instance > 0]):
        v = lum[instance == k]
        if len(v) >= min_points and v.mean() > 0:
            out.append(float(v.std() / v.mean()))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(parser)
    parser.add_argument("--rgb-gain", type=float, default=1.0, help="multiply the scans' colours by this first")
    parser.add_argument("--merge-overlap", type=float, default=SegmentOptions().merge_overlap,
                        help="segment's block-merging adoption threshold")
    args = parser.parse_args()

    model = open_model(args.model)
    data = open_dataset(args.data, seed=args.synthetic_seed)
    target = list(data.class_names)
    lut = class_lut(model.class_names, target, MAPS.get(args.map) if args.map else None)
    model_names = np.array(model.class_names)
    stuff_ids = [target.index(c) for c in data.stuff if c in target]
    model_stuff = [i for i, c in enumerate(model.class_names) if c in MODEL_STUFF]
    variants: dict[str, list[EvalScan]] = {v: [] for v in VARIANTS}
    called: dict[str, list[np.ndarray]] = {target[i]: [] for i in stuff_ids}
    stuff_in_instances: dict[str, list[np.ndarray]] = {target[i]: [] for i in stuff_ids}
    colours: dict[str, list[np.ndarray]] = {target[i]: [] for i in stuff_ids}
    spreads: dict[str, list[float]] = {target[i]: [] for i in stuff_ids}
    in_instance, of_stuff, of_unlabelled = 0, 0, 0
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    for ref in data.scenes_in(rooms):
        scan = ref.load()
        if scan.rgb is not None and args.rgb_gain != 1.0:
            scan = replace(scan, rgb=np.clip(scan.rgb.astype(np.float32) * args.rgb_gain, 0, 255).astype(np.uint8))
        seg, _ = segment_scan(scan, model, SegmentOptions(merge_overlap=args.merge_overlap))
        print(f"{ref.name}: {len(seg.instances)} instances", flush=True)
        gt_stuff = np.isin(scan.semantic, stuff_ids)
        for i in stuff_ids:
            m = scan.semantic == i
            called[target[i]].append(model_names[seg.semantic[m]])
            stuff_in_instances[target[i]].append(seg.instance[m] > 0)
            if scan.rgb is not None:
                colours[target[i]].append(scan.rgb[m].astype(np.float64) / 255)
                spreads[target[i]] += brightness_spreads(scan.rgb[m], scan.instance[m])
        inst = seg.instance > 0
        in_instance += int(inst.sum())
        of_stuff += int((inst & gt_stuff).sum())
        of_unlabelled += int((inst & (scan.semantic < 0)).sum())
        drops = (None, gt_stuff, gt_stuff | (scan.semantic < 0), np.isin(seg.semantic, model_stuff))
        for name, drop in zip(VARIANTS, drops):
            pred = seg.instance if drop is None else np.where(drop, 0, seg.instance)
            variants[name].append(EvalScan(scan.instance, scan.semantic, pred, lut[seg.semantic], seg.score, name=ref.name))

    print(f"\n# {args.model} on {args.data} {args.rooms} (colours x {args.rgb_gain}, merge overlap {args.merge_overlap})")
    for c, parts in called.items():
        names = np.concatenate(parts)
        if len(names) == 0:
            continue
        u, n = np.unique(names, return_counts=True)
        top = ", ".join(f"{x} {k / len(names):.2f}" for k, x in sorted(zip(n, u), reverse=True)[:3])
        print(f"{c}: {len(names)} points, called {c} {np.mean(names == c):.2f} (most: {top}); "
              f"in an instance {np.concatenate(stuff_in_instances[c]).mean():.2f}"
              + (f"; mean colour {np.concatenate(colours[c]).mean():.2f} of full scale" if colours[c] else "")
              + (f", brightness spread within an instance {100 * np.mean(spreads[c]):.0f} % of its mean" if spreads[c] else ""))
    if in_instance:
        print(f"points in predicted instances: {in_instance}; ground-truth stuff {of_stuff / in_instance:.2f}, "
              f"unlabelled {of_unlabelled / in_instance:.2f}")
    exclude = [c for c in target if c in data.stuff]
    for name, scans in variants.items():
        r = evaluate(scans, target, exclude)["class_agnostic"]
        print(f"{name:36s} AP50 {100 * r['AP50']:5.1f}  AP25 {100 * r['AP25']:5.1f}  mCov {100 * r['mCov']:5.1f}"
              f"  mPrec {100 * r['mPrec']:5.1f}  mRec {100 * r['mRec']:5.1f}")


if __name__ == "__main__":
    main()
