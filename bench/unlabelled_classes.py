"""What the unlabelled points of ScanNet scans are: NYU40 classes outside the benchmark's 20 (not a test).

    .venv/bin/python bench/unlabelled_classes.py --folder ../shared/data/scannet50k [--top 15]
    .venv/bin/python bench/unlabelled_classes.py --data "synthetic:indoor:8:furniture_per_m2=1,clutter=1.5"

Reads the preprocessed layout (``<scene>_sem_label.npy``, NYU40 ids, 0 = unannotated, and
``scannetv2-labels.combined.tsv`` for the names) and prints, over all scans of the folder, the
share of all points that are unlabelled for the ScanNet-20 classes (``data.scannet`` gives them
semantic -1), then each NYU40 class among them by its share of all points. A synthetic room
from ``icm3d synth`` labels every object unless its ``clutter`` setting adds unnamed ones;
``--data SPEC`` prints, for any dataset spec, the share of points with semantic -1 (and of those
in no instance either: annotated with nothing) and of instances made only of such points.
"""

from __future__ import annotations

import argparse
import csv
from collections import Counter
from pathlib import Path

import numpy as np

from icm3d_cli.data.classes import SCANNET20_NYU40_IDS
from icm3d_cli.data.datasets import open_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, help="a ScanNet folder in the preprocessed layout")
    parser.add_argument("--data", help="a dataset spec: share of semantic -1 points and instances")
    parser.add_argument("--top", type=int, default=15)
    args = parser.parse_args()
    if args.data:
        unlabelled_share(args.data)
    if args.folder:
        nyu40_breakdown(args, parser)
    if not (args.data or args.folder):
        parser.error("give --folder, --data or both")


def unlabelled_share(spec: str) -> None:
    points = unl_points = bare_points = instances = unl_instances = 0
    for ref in open_dataset(spec).scenes:
        scan = ref.load()
        unl = scan.semantic < 0
        points += scan.num_points
        unl_points += int(unl.sum())
        bare_points += int((unl & (scan.instance == 0)).sum())
        ids = np.unique(scan.instance[scan.instance > 0])
        labelled = np.unique(scan.instance[(scan.instance > 0) & ~unl])
        instances += len(ids)
        unl_instances += len(np.setdiff1d(ids, labelled))
    print(f"{spec}: semantic -1 on {unl_points / points:.3f} of the points, {bare_points / points:.3f} of all points in no "
          f"instance either (what loss.ignore_unlabelled leaves out of the instance losses); "
          f"{unl_instances} of {instances} instances ({unl_instances / max(instances, 1):.2f}) have no labelled point")


def nyu40_breakdown(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    names = {0: "unannotated"}
    with open(args.folder / "scannetv2-labels.combined.tsv", newline="") as fh:
        for row in csv.DictReader(fh, delimiter="\t"):
            names[int(row["nyu40id"])] = row["nyu40class"]
    files = sorted(args.folder.glob("*_sem_label.npy"))
    if not files:
        parser.error(f"no *_sem_label.npy in {args.folder}")
    counts: Counter[int] = Counter()
    total = 0
    for f in files:
        nyu = np.load(f).astype(np.int64)
        total += len(nyu)
        ids, n = np.unique(nyu[~np.isin(nyu, SCANNET20_NYU40_IDS)], return_counts=True)
        counts.update(dict(zip(ids.tolist(), n.tolist())))
    print(f"{len(files)} scans, {total} points; unlabelled for ScanNet-20: {sum(counts.values()) / total:.3f} of all points")
    for nyu_id, n in counts.most_common(args.top):
        print(f"  {nyu_id:3d} {names.get(nyu_id, '?'):20s} {n / total:.3f}")


if __name__ == "__main__":
    main()
