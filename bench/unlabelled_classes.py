"""What the unlabelled points of ScanNet scans are: NYU40 classes outside the benchmark's 20 (not a test).

    .venv/bin/python bench/unlabelled_classes.py --folder ../shared/data/scannet50k [--top 15]

Reads the preprocessed layout (``<scene>_sem_label.npy``, NYU40 ids, 0 = unannotated, and
``scannetv2-labels.combined.tsv`` for the names) and prints, over all scans of the folder, the
share of all points that are unlabelled for the ScanNet-20 classes (``data.scannet`` gives them
semantic -1), then each NYU40 class among them by its share of all points. A synthetic room
from ``icm3d synth`` labels every object unless its ``clutter`` setting adds unnamed ones.
"""

from __future__ import annotations

import argparse
import csv
from collections import Counter
from pathlib import Path

import numpy as np

SCANNET20_NYU40 = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, required=True)
    parser.add_argument("--top", type=int, default=15)
    args = parser.parse_args()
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
        ids, n = np.unique(nyu[~np.isin(nyu, list(SCANNET20_NYU40))], return_counts=True)
        counts.update(dict(zip(ids.tolist(), n.tolist())))
    print(f"{len(files)} scans, {total} points; unlabelled for ScanNet-20: {sum(counts.values()) / total:.3f} of all points")
    for nyu_id, n in counts.most_common(args.top):
        print(f"  {nyu_id:3d} {names.get(nyu_id, '?'):20s} {n / total:.3f}")


if __name__ == "__main__":
    main()
