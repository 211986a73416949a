"""Interleaved A/B of a block's neighbourhoods: pykdtree (what ``neighbours.py`` uses) against
Open3D's core ``NearestNeighborSearch`` for the same searches (not a test).

    OMP_WAIT_POLICY=PASSIVE OMP_NUM_THREADS=1 .venv/bin/python bench/neighbour_search_ab.py [--calls 150]
    OMP_WAIT_POLICY=PASSIVE OMP_NUM_THREADS=2 .venv/bin/python bench/neighbour_search_ab.py

Both sides share farthest-point sampling (Open3D) and compute ball queries, 3-NN and the cube
32-NN of one 4096-point block; calls alternate A, B, A, B... in one process, so a noisy host
hits both alike. Prints median / 25th percentile / min per side and how often pykdtree was faster.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_block import synthetic_block  # noqa: E402

from icm3d_cli.model import neighbours as nbm  # noqa: E402
from icm3d_cli.model.config import ModelConfig  # noqa: E402
from icm3d_cli.model.grid import cube_centres, cube_grid  # noqa: E402


def open3d_neighbourhoods(xyz: np.ndarray, config: ModelConfig) -> list[np.ndarray]:
    """The same searches with Open3D's core search (indices only)."""
    import open3d.core as o3c

    def tensor(a: np.ndarray) -> o3c.Tensor:
        return o3c.Tensor.from_numpy(np.ascontiguousarray(a, np.float32))

    out = []
    prev = xyz
    nns_prev = o3c.nns.NearestNeighborSearch(tensor(prev))
    spec = config.pointnet2
    for num, radius, k in zip(spec.npoints, spec.radii, spec.nsamples):
        centres = prev[nbm.farthest_point_sample(prev, num)]
        nns_prev.hybrid_index(float(radius))
        out.append(nns_prev.hybrid_search(tensor(centres), float(radius), int(k))[0].numpy())
        nns_c = o3c.nns.NearestNeighborSearch(tensor(centres))
        nns_c.knn_index()
        out.append(nns_c.knn_search(tensor(prev), 3)[0].numpy())
        prev, nns_prev = centres, nns_c
    nns0 = o3c.nns.NearestNeighborSearch(tensor(xyz))
    nns0.knn_index()
    centres = cube_centres(*cube_grid(xyz, config.num_cubes), config.num_cubes)
    out.append(nns0.knn_search(tensor(centres), config.cube_neighbours)[0].numpy())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=150)
    args = ap.parse_args()
    config = ModelConfig()
    xyz = synthetic_block(4096)[0].astype(np.float32)
    o3d_ms, kd_ms = [], []
    for i in range(args.calls + 10):
        t0 = time.perf_counter()
        open3d_neighbourhoods(xyz, config)
        t1 = time.perf_counter()
        nbm.compute_neighbourhoods(xyz, config)
        t2 = time.perf_counter()
        if i >= 10:  # warm-up
            o3d_ms.append(1000 * (t1 - t0))
            kd_ms.append(1000 * (t2 - t1))
    a, b = np.array(o3d_ms), np.array(kd_ms)
    for name, v in (("Open3D core search", a), ("pykdtree (shipped)", b)):
        print(f"{name:20s} median {np.median(v):6.1f}  p25 {np.percentile(v, 25):6.1f}  min {v.min():6.1f} ms")
    print(f"pykdtree faster in {100 * np.mean(b < a):.0f} % of {len(a)} pairs")


if __name__ == "__main__":
    main()
