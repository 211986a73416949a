"""How the network's time per 4096-point block drifts within one process (host noise vs. process).

    .venv/bin/python bench/network_drift.py [--seconds 90] [--threads 2] [--probes]

Times the folded fp32 network of the default architecture (as ``bench_block.py`` builds it) on
one synthetic block again and again, and prints the median of each sample of 20 calls with the
median of 10 neighbourhood computations beside it (``network/neighbourhoods`` ms). If one
process's figures move between groups over time, the groups ``bench_block.py`` shows from run to
run come from the host, not from anything a process sets up. ``--probes`` prints one line per
sample instead, with three probes timed between the network calls (median ms of 50 calls): a
4096 x 128 x 128 matmul (matmul throughput), an add of two 8 MB tensors (memory bandwidth) and
a pykdtree 32-NN query of 2,000 points (the other library's threads); if the network slows while
they do not, the slow group is none of those.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_block import _warm_bn, synthetic_block, timeit  # noqa: E402

from icm3d_cli.allocator import keep_freed_memory  # noqa: E402
from icm3d_cli.model import neighbours as nbm  # noqa: E402
from icm3d_cli.model.config import ModelConfig  # noqa: E402
from icm3d_cli.model.fold import to_inference  # noqa: E402
from icm3d_cli.model.network import build_network, infer  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--probes", action="store_true", help="also time a matmul, an add and a kNN query, a line per sample")
    args = ap.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    xyz, feats_np, _, _ = synthetic_block(4096)
    config = ModelConfig(points_per_block=4096)
    nb = nbm.compute_neighbourhoods(xyz, config)
    feats = torch.from_numpy(feats_np)[None]
    net = to_inference(_warm_bn(build_network(config), feats, nb))
    a, w = torch.randn(4096, 128), torch.randn(128, 128)
    x, y = torch.randn(32768, 64), torch.randn(32768, 64)
    start, samples = time.time(), []
    while time.time() - start < args.seconds:
        network, _ = timeit(lambda: infer(net, feats, nb), 20)
        if args.probes:
            with torch.inference_mode():
                matmul, _ = timeit(lambda: torch.mm(a, w), 50)
                add, _ = timeit(lambda: torch.add(x, y), 50)
            query, _ = timeit(lambda: nbm.knn(xyz, xyz[:2000], 32), 50)
            print(f"network {network:5.1f}  matmul {matmul:5.2f}  add {add:5.2f}  knn {query:5.2f}", flush=True)
            continue
        neighbourhoods, _ = timeit(lambda: nbm.compute_neighbourhoods(xyz, config), 10)
        samples.append(f"{network:.0f}/{neighbourhoods:.0f}")
    if samples:
        print(" ".join(samples))


if __name__ == "__main__":
    main()
