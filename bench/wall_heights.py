"""How high a dataset's walls reach: per scan, the top of its walls along the room (not a test).

    .venv/bin/python bench/wall_heights.py --data scannet:../shared/data/scannet50k
    .venv/bin/python bench/wall_heights.py --data synthetic:indoor:4:partial_height=1 --synthetic-seed 9000

Per scan: heights above the floor (the median z of the floor points) of the highest wall point
in every 0.5 m x 0.5 m cell of the floor plan holding at least 30 wall points — their tenth
percentile, median and ninetieth percentile — and of the scan's top (99.9th percentile of all
points). Real handheld scans end their walls well below the top of the scan; synthetic rooms
run them floor to ceiling unless ``partial_height`` cuts them.
"""

from __future__ import annotations

import argparse

import numpy as np


def wall_tops(xyz: np.ndarray, is_wall: np.ndarray, floor_z: float, cell: float = 0.5, min_points: int = 30) -> np.ndarray:
    """Height above ``floor_z`` of the highest wall point of each floor-plan cell with enough of them."""
    cells = np.floor(xyz[is_wall, :2] / cell).astype(np.int64)
    z = xyz[is_wall, 2].astype(np.float64) - floor_z
    keys, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    tops = np.full(len(keys), -np.inf)
    np.maximum.at(tops, inverse.reshape(-1), z)
    return tops[counts >= min_points]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--synthetic-seed", type=int, default=9000)
    args = parser.parse_args()

    from icm3d_cli.data.datasets import open_dataset

    data = open_dataset(args.data, seed=args.synthetic_seed)
    names = list(data.class_names)
    if "wall" not in names or "floor" not in names:
        raise SystemExit(f"{args.data} has no wall and floor classes")
    wall, floor = names.index("wall"), names.index("floor")
    for ref in data.scenes:
        scan = ref.load()
        if scan.semantic is None or not (scan.semantic == floor).any():
            print(f"{ref.name}: no floor labels")
            continue
        floor_z = float(np.median(scan.xyz[scan.semantic == floor, 2]))
        tops = wall_tops(scan.xyz, scan.semantic == wall, floor_z)
        top = float(np.quantile(scan.xyz[:, 2] - floor_z, 0.999))
        if len(tops) == 0:
            print(f"{ref.name}: scan top {top:.2f} m; no wall cell")
            continue
        q10, q50, q90 = np.quantile(tops, [0.1, 0.5, 0.9])
        print(f"{ref.name}: scan top {top:.2f} m; wall tops over {len(tops)} cells: "
              f"10th percentile {q10:.2f}, median {q50:.2f}, 90th {q90:.2f} m")


if __name__ == "__main__":
    main()
