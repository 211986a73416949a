"""A model on scans with ground-truth walls, floors or unlabelled points taken out *before* it runs.

    .venv/bin/python bench/clean_input_eval.py --model models/indoor-synthetic \
        --data scannet:../shared/data/scannet50k --map scannet20 --drop stuff,stuff+unlabelled

An oracle of the input, not of the output (``bench/stuff_diagnosis.py`` takes such points out of
the predicted instances afterwards): for each ``--drop`` variant, every scan loses those points
(``stuff``: the dataset's stuff classes, e.g. wall and floor; ``wall``, ``floor``: one of them;
``unlabelled``: semantic -1; ``low``: every point within 6 cm above the scan's 1st percentile
of height, a floor found without ground truth;
``planes``: the large planes of the classical baseline, found without ground truth;
``predicted``: the points the model itself calls wall, floor or ceiling on a first pass over the
whole scan, also without ground truth), is
segmented as ``segment`` does, and the removed points come back without an instance. Scored
with the ``evaluate`` metrics against the whole scan (stuff excluded, as in ``eval_model.py``),
on all scans and on the ``--rooms`` given. A large gain says the model's instances are spoilt by
what else its blocks hold, not by the objects themselves.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_model import MAPS, add_model_data_arguments  # noqa: E402

from icm3d_cli.baselines.classical import ClassicalSettings, remove_planes  # noqa: E402
from icm3d_cli.data.datasets import open_dataset  # noqa: E402
from icm3d_cli.metrics.evaluate import evaluate  # noqa: E402
from icm3d_cli.metrics.inputs import EvalScan  # noqa: E402
from icm3d_cli.pipeline.evaluate import class_lut  # noqa: E402
from icm3d_cli.pipeline.models import open_model  # noqa: E402
from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan  # noqa: E402
from icm3d_cli.scan import Scan  # noqa: E402

KINDS = ("stuff", "wall", "floor", "unlabelled", "low", "planes", "predicted")
LOW_BAND = 0.06  # metres above the 1st percentile of z that ``low`` takes for floor
MODEL_STUFF = ("wall", "floor", "ceiling")


def dropped_points(scan: Scan, kinds: set[str], stuff_ids: list[int], first_pass: np.ndarray | None = None,
                   model_stuff: list[int] = ()) -> np.ndarray:
    """Boolean mask (N,) of the points ``kinds`` removes (see the module docstring);
    ``first_pass``: the model's semantic labels of the whole scan, for ``predicted``."""
    drop = np.zeros(scan.num_points, bool)
    if "predicted" in kinds:
        drop |= np.isin(first_pass, model_stuff)
    if "stuff" in kinds:
        drop |= np.isin(scan.semantic, stuff_ids)
    for name in ("wall", "floor"):
        if name in kinds and scan.class_names is not None and name in scan.class_names:
            drop |= scan.semantic == scan.class_names.index(name)
    if "unlabelled" in kinds:
        drop |= scan.semantic < 0
    if "low" in kinds:
        z = scan.xyz[:, 2]
        drop |= z < np.percentile(z, 1) + LOW_BAND
    if "planes" in kinds:
        drop |= remove_planes(scan.local_xyz().astype(np.float64), ClassicalSettings())
    return drop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_model_data_arguments(parser)
    parser.add_argument("--drop", default="stuff,stuff+unlabelled",
                        help="comma-separated variants, each a '+'-joined set of: " + ", ".join(KINDS))
    args = parser.parse_args()
    variants = ["none"] + [v.strip() for v in args.drop.split(",") if v.strip()]
    for v in variants[1:]:
        unknown = set(v.split("+")) - set(KINDS)
        if unknown:
            parser.error(f"--drop {v}: unknown kind {sorted(unknown)[0]!r} (kinds: {', '.join(KINDS)})")

    model = open_model(args.model)
    data = open_dataset(args.data, seed=args.synthetic_seed)
    target = list(data.class_names)
    lut = class_lut(model.class_names, target, MAPS.get(args.map) if args.map else None)
    stuff_ids = [target.index(c) for c in data.stuff if c in target]
    rooms = [r.strip() for r in args.rooms.split(",") if r.strip()]
    scored: dict[str, list[EvalScan]] = {v: [] for v in variants}
    chosen_rooms = {ref.room for ref in data.scenes_in(rooms)} if rooms else set()
    model_stuff = [i for i, c in enumerate(model.class_names) if c in MODEL_STUFF]
    for ref in data.scenes_in(()):
        scan = ref.load()
        whole, _ = segment_scan(scan, model, SegmentOptions())
        for variant in variants:
            kinds = set(variant.split("+")) - {"none"}
            keep = ~dropped_points(scan, kinds, stuff_ids, whole.semantic, model_stuff)
            seg = whole if not kinds else segment_scan(scan.subset(keep), model, SegmentOptions())[0]
            instance = np.zeros(scan.num_points, np.int32)
            semantic = np.full(scan.num_points, -1, np.int64)
            score = np.zeros(scan.num_points, np.float32)
            instance[keep], semantic[keep], score[keep] = seg.instance, lut[seg.semantic], seg.score
            scored[variant].append(EvalScan(scan.instance, scan.semantic, instance, semantic, score, name=ref.room))
        print(f"{ref.name}: done", flush=True)

    exclude = [c for c in target if c in data.stuff]
    subsets = [("all scans", None)] + ([(f"rooms {args.rooms}", chosen_rooms)] if rooms else [])
    print(f"\n# {args.model} on {args.data}: class-agnostic AP / AP50 / AP25 / mCov / mPrec / mRec, per-class AP50")
    for label, keep_rooms in subsets:
        for variant, scans in scored.items():
            chosen = [s for s in scans if keep_rooms is None or s.name in keep_rooms]
            r = evaluate(chosen, target, exclude)
            ag = r["class_agnostic"]
            print(f"{label:24s} drop {variant:24s} " + " / ".join(f"{100 * ag[k]:.1f}" for k in ("AP", "AP50", "AP25", "mCov", "mPrec", "mRec"))
                  + f"   per-class AP50 {100 * r['scannet']['AP50']:.1f}")


if __name__ == "__main__":
    main()
