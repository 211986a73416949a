"""How the network's time per 4096-point block drifts within one process (host noise vs. process).

    .venv/bin/python bench/network_drift.py [--seconds 90] [--threads 2]

Times the folded fp32 network of the default architecture (as ``bench_block.py`` builds it) on
one synthetic block again and again, and prints the median of each sample of 20 calls with the
median of 10 neighbourhood computations beside it (``network/neighbourhoods`` ms). If one
process's figures move between groups over time, the groups ``bench_block.py`` shows from run to
run come from the host, not from anything a process sets up.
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
    args = ap.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    xyz, feats_np, _, _ = synthetic_block(4096)
    config = ModelConfig(points_per_block=4096)
    nb = nbm.compute_neighbourhoods(xyz, config)
    feats = torch.from_numpy(feats_np)[None]
    net = to_inference(_warm_bn(build_network(config), feats, nb))
    start, samples = time.time(), []
    while time.time() - start < args.seconds:
        network, _ = timeit(lambda: infer(net, feats, nb), 20)
        neighbourhoods, _ = timeit(lambda: nbm.compute_neighbourhoods(xyz, config), 10)
        samples.append(f"{network:.0f}/{neighbourhoods:.0f}")
    print(" ".join(samples))


if __name__ == "__main__":
    main()
