"""Where a model's instances go wrong on whole scans: walls, floors and unlabelled points (not a test).

    .venv/bin/python bench/stuff_diagnosis.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --rooms scene0006,scene0007 --map scannet20 [--rgb-gain 1.4]

Segments every scan as ``segment`` does and prints:

- per stuff class of the dataset (wall, floor, ...): the share of its points the model calls that
  class, the classes it calls them most, the share it puts into an instance, and its points' mean
  colour (r, g, b averaged, 0-1, after ``--rgb-gain``) and how much the brightness varies within
  one instance of the class (standard deviation over mean, averaged over instances of 200 points
  or more: uneven lighting);
- of all points in predicted instances: the share that are ground-truth stuff, unlabelled, points
  of the object the instance is mostly made of, and points of other objects;
- for the predicted instances made mostly of object points, measured against that object (their
  best ground-truth match): median size ratio, coverage (share of the object's points taken) and
  purity (share of the instance that is the object). Fragments show as low coverage with high
  purity, blobs as the reverse;
- class-agnostic AP50 / AP25 / mCov / mPrec / mRec as ``evaluate`` computes them, for the
  predictions as they are and with oracle clean-ups of the predicted instances: ground-truth
  stuff points taken out; stuff and unlabelled points taken out; and the points the model
  itself calls stuff taken out (what a decoder could do without ground truth); and two geometric
  clean-ups without ground truth: the large planes the classical baseline removes (RANSAC,
  :func:`~icm3d_cli.baselines.classical.remove_planes`) taken out, and every instance split into
  its connected parts (DBSCAN, 6 cm; parts under 30 points dropped);
- how many predicted instances the metrics drop because their points' most frequent class is a
  stuff class (wall, floor: not instances in the benchmark), and the scores with those instances
  kept (their points' stuff classes read as an object class): what the model's semantics, not
  its masks, cost it.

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

from icm3d_cli.baselines.classical import ClassicalSettings, dbscan, remove_planes  # noqa: E402
from icm3d_cli.data.datasets import open_dataset  # noqa: E402
from icm3d_cli.metrics.evaluate import evaluate  # noqa: E402
from icm3d_cli.metrics.inputs import EvalScan  # noqa: E402
from icm3d_cli.pipeline.evaluate import class_lut  # noqa: E402
from icm3d_cli.pipeline.models import open_model  # noqa: E402
from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan  # noqa: E402

MODEL_STUFF = ("wall", "floor", "ceiling")
VARIANTS = ("as predicted", "GT stuff out (oracle)", "GT stuff + unlabelled out (oracle)", "predicted stuff out",
            "large planes out (RANSAC)", "split into connected parts", "stuff-voted instances kept")
SPLIT_EPS, SPLIT_MIN_POINTS = 0.06, 30


def connected_parts(xyz: np.ndarray, instance: np.ndarray) -> np.ndarray:
    """Every instance (id > 0) split into its DBSCAN clusters (``SPLIT_EPS``); parts under
    ``SPLIT_MIN_POINTS`` points and DBSCAN noise lose their instance."""
    out = np.zeros_like(instance)
    next_id = 1
    for k in np.unique(instance[instance > 0]):
        rows = np.flatnonzero(instance == k)
        labels = dbscan(xyz[rows], SPLIT_EPS, 5)
        for c in np.unique(labels[labels >= 0]):
            part = rows[labels == c]
            if len(part) >= SPLIT_MIN_POINTS:
                out[part] = next_id
                next_id += 1
    return out


def match_figures(gt_instance: np.ndarray, gt_object: np.ndarray, instance: np.ndarray) -> tuple[list, np.ndarray]:
    """``([(size ratio, coverage, purity) per object-majority instance], composition)``:
    composition = points of all predicted instances that are their main object's, and other
    objects'. An instance's main object is the ground-truth object holding most of its points."""
    figures, own, other = [], 0, 0
    for k in np.unique(instance[instance > 0]):
        rows = instance == k
        objects = gt_instance[rows & gt_object]
        if len(objects) == 0:
            continue
        ids, counts = np.unique(objects, return_counts=True)
        main, shared = ids[counts.argmax()], int(counts.max())
        own, other = own + shared, other + len(objects) - shared
        if 2 * len(objects) > rows.sum():
            size = int((gt_instance == main).sum())
            figures.append((rows.sum() / size, shared / size, shared / rows.sum()))
    return figures, np.array([own, other])


def keep_stuff_voted(instance: np.ndarray, semantic: np.ndarray, stuff_ids: list[int], object_id: int) -> tuple[np.ndarray, int, int]:
    """``(semantic, instances voted stuff, their points)``: the semantic labels with the stuff
    (and -1) labels of instance points read as ``object_id``, so that no instance counts as
    stuff, and how many instances (and points) had a stuff class as their most frequent one."""
    out, voted, points = semantic.copy(), 0, 0
    for k in np.unique(instance[instance > 0]):
        rows = instance == k
        labels = semantic[rows]
        ids, counts = np.unique(labels, return_counts=True)
        if ids[counts.argmax()] in stuff_ids:
            voted, points = voted + 1, points + int(rows.sum())
        out[rows & (np.isin(semantic, stuff_ids) | (semantic < 0))] = object_id
    return out, voted, points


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
    instances, stuff_voted, stuff_voted_points = 0, 0, 0
    object_id = next(i for i, c in enumerate(target) if c not in data.stuff)
    objects_in_instances = np.zeros(2, np.int64)
    matches: list = []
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
        gt_object = (scan.semantic >= 0) & ~gt_stuff & (scan.instance > 0)
        figures, composition = match_figures(scan.instance, gt_object, seg.instance)
        matches += figures
        objects_in_instances += composition
        xyz = scan.local_xyz().astype(np.float64)
        drops = (gt_stuff, gt_stuff | (scan.semantic < 0), np.isin(seg.semantic, model_stuff),
                 remove_planes(xyz, ClassicalSettings()))
        preds = [seg.instance, *(np.where(drop, 0, seg.instance) for drop in drops), connected_parts(xyz, seg.instance)]
        semantic = lut[seg.semantic]
        kept_semantic, voted, voted_points = keep_stuff_voted(seg.instance, semantic, stuff_ids, object_id)
        instances += len(np.unique(seg.instance[seg.instance > 0]))
        stuff_voted, stuff_voted_points = stuff_voted + voted, stuff_voted_points + voted_points
        for name, pred in zip(VARIANTS[:-1], preds, strict=True):
            variants[name].append(EvalScan(scan.instance, scan.semantic, pred, semantic, seg.score, name=ref.name))
        variants[VARIANTS[-1]].append(EvalScan(scan.instance, scan.semantic, seg.instance, kept_semantic, seg.score, name=ref.name))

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
        own, other = objects_in_instances / in_instance
        print(f"points in predicted instances: {in_instance}; ground-truth stuff {of_stuff / in_instance:.2f}, "
              f"unlabelled {of_unlabelled / in_instance:.2f}, their main object {own:.2f}, other objects {other:.2f}")
    if matches:
        ratio, coverage, purity = np.median(np.array(matches), axis=0)
        print(f"{len(matches)} instances mostly of one object, against it (median): size ratio {ratio:.2f}, "
              f"coverage {coverage:.2f}, purity {purity:.2f}")
    if instances:
        print(f"{instances} predicted instances, {stuff_voted} of them voted {' / '.join(target[i] for i in stuff_ids)} "
              f"({stuff_voted_points / max(in_instance, 1):.2f} of the instance points): not instances to the metrics")
    exclude = [c for c in target if c in data.stuff]
    for name, scans in variants.items():
        r = evaluate(scans, target, exclude)["class_agnostic"]
        print(f"{name:36s} AP50 {100 * r['AP50']:5.1f}  AP25 {100 * r['AP25']:5.1f}  mCov {100 * r['mCov']:5.1f}"
              f"  mPrec {100 * r['mPrec']:5.1f}  mRec {100 * r['mRec']:5.1f}")


if __name__ == "__main__":
    main()
