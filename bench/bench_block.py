"""Per-block timings of the ICM-3D model on this CPU (not a test; prints a table).

    .venv/bin/python bench/bench_block.py [--points 4096] [--repeat 30] [--threads 2] [--no-memory] [--glibc-malloc]
                                          [--model models/indoor-synthetic]

For one synthetic block (a 1 m x 1 m column: floor, a wall, a few boxes) it times, in milliseconds
(median and min over ``--repeat`` runs; the machine may be shared, so the min is the steadier figure):

- neighbourhoods: FPS (Open3D), ball queries, 3-NN, cube-centre kNN (pykdtree; the cube kNN
  also with Open3D's core search for comparison), the whole set without the cube kNN (what
  decoding by votes needs), and the naive pure-torch version (cdist/topk, Python-loop FPS);
- backbone, each head, and the whole network: BatchNorm-folded fp32, folded bf16 (pure bf16
  weights), unfolded eval fp32, per-block normalisation (``model.norm = "block"``, which does not
  fold), and the naive textbook forward (explicit grouping, gathered means);
- decode of oracle-like predictions (a few dozen candidates) and of a confused model (500 cap);
- totals per block: neighbourhoods + network + project heads (fp32 and bf16), flatten, naive, and
  the vote-decoding path (no cube kNN, no cube score head); with ``--model``, that model's
  network (its trained weights, folded) with and without the cube kNN / score head;
- peak memory above the set-up, per pipeline (each run in a forked child, ``ru_maxrss``);
- minor page faults per network forward;
- the compute rate: the fp32 project network's matmul FLOPs per block (torch's
  ``FlopCounterMode``) over its best time, next to what one matmul of a typical layer's shape
  reaches on this host, so runs on different machines can be told apart by what the host gives.

Like the ``icm3d`` command it first applies :func:`icm3d_cli.allocator.keep_freed_memory` (glibc
keeps freed blocks for reuse); ``--glibc-malloc`` leaves glibc's defaults, for comparison.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from icm3d_cli.allocator import keep_freed_memory  # noqa: E402
from icm3d_cli.model import neighbours as nbm  # noqa: E402
from icm3d_cli.model import reference as ref  # noqa: E402
from icm3d_cli.model.checkpoint import load_model  # noqa: E402
from icm3d_cli.model.config import ModelConfig  # noqa: E402
from icm3d_cli.model.decode import DecodeSettings, decode_block  # noqa: E402
from icm3d_cli.model.fold import to_inference  # noqa: E402
from icm3d_cli.model.grid import cube_centres, cube_grid  # noqa: E402
from icm3d_cli.model.network import Predictions, build_network, cast_inputs, infer  # noqa: E402
from icm3d_cli.model.targets import build_targets  # noqa: E402


def synthetic_block(n: int, seed: int = 0):
    """A room-like column: floor (30 %), one wall (20 %), 6 boxes (instances 1..6)."""
    rng = np.random.default_rng(seed)
    parts, inst, sem = [], [], []
    n_floor, n_wall = int(0.3 * n), int(0.2 * n)
    parts.append(np.c_[rng.random((n_floor, 2)), np.zeros(n_floor)])
    parts.append(np.c_[rng.random(n_wall), np.zeros(n_wall), rng.random(n_wall) * 2.5])
    inst += [np.zeros(n_floor), np.zeros(n_wall)]
    sem += [np.ones(n_floor), np.full(n_wall, 2)]
    rest = n - n_floor - n_wall
    sites = [(0.2, 0.25), (0.5, 0.25), (0.8, 0.25), (0.2, 0.7), (0.5, 0.7), (0.8, 0.7)]
    for k, (x, y) in enumerate(sites):
        m = rest // 6 if k < 5 else rest - 5 * (rest // 6)
        half = rng.uniform(0.05, 0.1, 3)
        centre = np.array([x, y, rng.uniform(0.2, 1.8)])
        # points on the box surface
        p = (rng.random((m, 3)) * 2 - 1)
        face = rng.integers(0, 3, m)
        p[np.arange(m), face] = np.sign(p[np.arange(m), face])
        parts.append(centre + p * half)
        inst.append(np.full(m, k + 1))
        sem.append(np.full(m, 3 + k % 5))
    xyz = np.concatenate(parts).astype(np.float32)
    rgb = rng.random((n, 3)).astype(np.float32)
    feats = np.c_[xyz - xyz.mean(0), rgb, xyz / np.array([10.0, 10.0, 3.0])].astype(np.float32)
    return xyz, feats, np.concatenate(inst).astype(np.int64), np.concatenate(sem).astype(np.int64)


def open3d_knn(points: np.ndarray, queries: np.ndarray, k: int) -> np.ndarray:
    """The cube kNN with Open3D's core search (what neighbours.py used before pykdtree)."""
    import open3d.core as o3c

    nns = o3c.nns.NearestNeighborSearch(o3c.Tensor.from_numpy(np.ascontiguousarray(points, np.float32)))
    nns.knn_index()
    idx, _ = nns.knn_search(o3c.Tensor.from_numpy(np.ascontiguousarray(queries, np.float32)), k)
    return idx.numpy().astype(np.int64)


def timeit(fn, repeat: int) -> tuple[float, float]:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000.0)
    return statistics.median(times), min(times)


def network_gflop(net, feats, nb) -> float:
    """Matmul FLOPs of one forward (torch's ``FlopCounterMode``: the linear layers), in GFLOP."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        infer(net, feats, nb)
    return counter.get_total_flops() / 1e9


def matmul_gflops(rows: int, inner: int, cols: int, repeat: int) -> float:
    """GFLOP/s of one ``(rows, inner) @ (inner, cols)`` fp32 matmul at its best time."""
    a, b = torch.randn(rows, inner), torch.randn(inner, cols)
    _, best = timeit(lambda: a @ b, repeat)
    return 2.0 * rows * inner * cols / (best / 1000.0) / 1e9


def load() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _warm_bn(net, feats, nb):
    net.train()
    with torch.no_grad():
        for _ in range(2):
            net(feats, nb)
    return net.eval()


def _rss_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise OSError(field)


def peak_mib(fn) -> float:
    """Growth of the peak resident set (VmHWM, reset through /proc/self/clear_refs) while ``fn``
    runs, in MiB; falls back to ru_maxrss growth where the reset is not allowed."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        before = _rss_kib("VmRSS")
        fn()
        return (_rss_kib("VmHWM") - before) / 1024.0
    except OSError:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        fn()
        return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024.0


MEMORY_CASES = (
    "neighbourhoods (compiled)",
    "neighbourhoods (naive)",
    "network project fp32 (folded)",
    "network project bf16 (folded)",
    "network flatten fp32 (folded)",
    "network project naive",
    "decode (confused model, 500-candidate cap)",
)


def memory_case(case: str, points: int) -> float:
    """Set up what ``case`` needs, then measure its first run (a cold block: what a CLI call pays)."""
    xyz, feats_np, *_ = synthetic_block(points)
    paradigm = "flatten" if "flatten" in case else "project"
    config = ModelConfig(paradigm=paradigm, points_per_block=points)
    nb = nbm.compute_neighbourhoods(xyz, config)
    feats = torch.from_numpy(feats_np)[None]
    net = build_network(config).eval()
    if case.startswith("neighbourhoods (compiled"):
        fn = lambda: nbm.compute_neighbourhoods(xyz, config)  # noqa: E731
    elif case.startswith("neighbourhoods (naive"):
        fn = lambda: ref.neighbourhoods_naive(xyz, config)  # noqa: E731
    elif case.endswith("naive"):
        fn = lambda: torch.inference_mode()(ref.forward_naive)(net, feats, nb)  # noqa: E731
    elif case.startswith("decode"):
        g = torch.Generator().manual_seed(0)
        pred = Predictions(cube_score=torch.rand(config.num_cube_total, generator=g) * 0.7 + 0.3,
                           sem_prob=torch.rand(points, config.num_classes, generator=g),
                           proj=torch.rand(points, 3, config.num_cubes, generator=g))
        settings = DecodeSettings.from_config(config)
        fn = lambda: decode_block(pred, settings)  # noqa: E731
    else:
        inf = to_inference(net, dtype=torch.bfloat16 if "bf16" in case else torch.float32)
        fn = lambda: infer(inf, feats, nb)  # noqa: E731
    return peak_mib(fn)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--model", help="also time this model folder's network (e.g. models/indoor-synthetic)")
    ap.add_argument("--memory-case", help=argparse.SUPPRESS)
    ap.add_argument("--glibc-malloc", action="store_true", help="keep glibc's malloc defaults (the CLI changes them)")
    args = ap.parse_args()
    tuned = False if args.glibc_malloc else keep_freed_memory()
    torch.set_num_threads(args.threads)
    if args.memory_case:
        print(f"{memory_case(args.memory_case, args.points):.1f}")
        return
    torch.manual_seed(0)
    r = args.repeat

    print(f"# bench_block: {args.points} points per block, torch {torch.__version__}, {args.threads} threads, "
          f"malloc: {'freed memory kept (as icm3d)' if tuned else 'glibc defaults'}, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}")
    print(f"# {load()}")
    xyz, feats_np, instance, semantic = synthetic_block(args.points)
    configs = {p: ModelConfig(paradigm=p, points_per_block=args.points) for p in ("project", "flatten")}
    config = configs["project"]
    nb = nbm.compute_neighbourhoods(xyz, config)
    feats = torch.from_numpy(feats_np)[None]
    rows: list[tuple[str, float, float]] = []

    def add(name, fn, repeat=r):
        med, best = timeit(fn, repeat)
        rows.append((name, med, best))
        return med, best

    # ---- neighbourhoods
    spec = config.pointnet2
    levels = [xyz] + [t[0].numpy() for t in nb.level_xyz]
    add("nb: FPS (4 levels)", lambda: [nbm.farthest_point_sample(levels[i], spec.npoints[i]) for i in range(4)])
    add("nb: ball query (4 levels)", lambda: [nbm.ball_query(levels[i], levels[i + 1], spec.radii[i], spec.nsamples[i])
                                              for i in range(4)])
    add("nb: 3-NN interpolation (4 levels)", lambda: [nbm.three_nn(levels[i], levels[i + 1]) for i in range(4)])
    centres = cube_centres(*cube_grid(xyz, config.num_cubes), config.num_cubes)
    add("nb: cube-centre 32-NN (8000 cubes)", lambda: nbm.knn(xyz, centres, config.cube_neighbours))
    add("nb: cube-centre 32-NN, Open3D core search (comparison)", lambda: open3d_knn(xyz, centres, config.cube_neighbours))
    nb_fast = add("neighbourhoods (compiled, total)", lambda: nbm.compute_neighbourhoods(xyz, config))
    nb_lean = add("neighbourhoods (compiled, no cube kNN: vote decoding)",
                  lambda: nbm.compute_neighbourhoods(xyz, config, cubes=False))
    nb_naive = add("neighbourhoods (naive torch cdist/topk)", lambda: ref.neighbourhoods_naive(xyz, config), max(3, r // 10))
    lean = nbm.compute_neighbourhoods(xyz, config, cubes=False)

    # ---- networks
    base = {p: _warm_bn(build_network(c), feats, nb) for p, c in configs.items()}
    nets = {
        "fp32": {p: to_inference(n) for p, n in base.items()},
        "bf16": {p: to_inference(n, dtype=torch.bfloat16) for p, n in base.items()},
    }
    totals = {}
    for prec, by_paradigm in nets.items():
        net = by_paradigm["project"]
        f, nbp = cast_inputs(feats, nb, next(net.parameters()).dtype)
        with torch.inference_mode():
            bb = add(f"backbone PointNet++ ({prec}, folded)", lambda: net.backbone(f, nbp))
            pf = net.backbone(f, nbp)
            add(f"head project ({prec})", lambda: net.category(pf))
            add(f"head flatten ({prec})", lambda: by_paradigm["flatten"].category(pf))
            add(f"head cube score ({prec})", lambda: net.score(pf, nbp.cube_idx))
            add(f"head semantic ({prec})", lambda: net.semantic(pf))
        totals[prec] = {p: add(f"network {p} ({prec}, folded, + sigmoid/softmax)", lambda n=n: infer(n, feats, nb))
                        for p, n in by_paradigm.items()}
    net_lean = add("network project (fp32, folded, no score head: vote decoding)",
                   lambda: infer(nets["fp32"]["project"], feats, lean))
    shipped = {}
    if args.model:
        net_m, config_m = load_model(args.model)
        net_m, name = to_inference(net_m), Path(args.model).name
        shipped["full"] = add(f"network of {name} (fp32, folded)", lambda: infer(net_m, feats, nb))
        lean_m = nbm.compute_neighbourhoods(xyz, config_m, cubes=False)
        shipped["lean"] = add(f"network of {name} (fp32, folded, no score head)", lambda: infer(net_m, feats, lean_m))
        shipped["nb"] = add(f"neighbourhoods of {name} (no cube kNN)",
                            lambda: nbm.compute_neighbourhoods(xyz, config_m, cubes=False))
        shipped["candidates"] = DecodeSettings.from_config(config_m).candidates
    nb2 = nbm.stack_neighbourhoods([nb, nb])
    f2 = torch.cat([feats, feats])
    faults = {}
    for batch, (f_b, nb_b) in ((1, (feats, nb)), (2, (f2, nb2))):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(10):
            infer(nets["fp32"]["project"], f_b, nb_b)
        faults[batch] = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10
    med2, min2 = timeit(lambda: infer(nets["fp32"]["project"], f2, nb2), r)
    rows.append(("network project (fp32, folded, batch 2, per block)", med2 / 2, min2 / 2))
    unfolded = add("network project (fp32, eval, BN unfolded)", lambda: infer(base["project"], feats, nb))
    block_norm_net = to_inference(build_network(config.replace(norm="block")))
    block_norm = add("network project (fp32, model.norm=block)", lambda: infer(block_norm_net, feats, nb))
    with torch.inference_mode():
        naive_net = add("network project (naive textbook forward)", lambda: ref.forward_naive(base["project"], feats, nb), max(5, r // 3))

    # ---- decode
    targets = build_targets(xyz, instance, semantic, config)
    g = torch.Generator().manual_seed(0)
    oracle = Predictions(
        cube_score=(targets.score * 0.8 + torch.rand(config.num_cube_total, generator=g) * 0.302).clamp(max=1),
        sem_prob=torch.nn.functional.one_hot(torch.from_numpy(np.clip(semantic, 0, None)), config.num_classes).float(),
        proj=(targets.proj * 0.9 + torch.rand(targets.proj.shape, generator=g) * 0.08),
    )
    settings = DecodeSettings.from_config(config)
    n_cand = int((oracle.cube_score > settings.score_threshold).sum())
    found = decode_block(oracle, settings)
    dec = add(f"decode (oracle-like: {n_cand} candidates -> {len(found)} instances)", lambda: decode_block(oracle, settings))
    # a confused model: every cube above threshold, noisy projections (worst case, hits the cap)
    confused = Predictions(cube_score=torch.rand(config.num_cube_total, generator=g) * 0.7 + 0.3,
                           sem_prob=torch.rand(args.points, config.num_classes, generator=g),
                           proj=torch.rand(args.points, 3, config.num_cubes, generator=g))
    add(f"decode (confused model: {config.num_cube_total} candidates, cap {settings.max_candidates})",
        lambda: decode_block(confused, settings), max(5, r // 3))

    # ---- table
    width = max(len(n) for n, *_ in rows) + 2
    print(f"\n{'step'.ljust(width)}{'median ms':>11}{'min ms':>9}")
    for name, med, best in rows:
        print(f"{name.ljust(width)}{med:11.2f}{best:9.2f}")
    print(f"\n{'per block (neighbourhoods + network)'.ljust(width)}{'median ms':>11}{'min ms':>9}")
    for label, net_t in [("fp32 project (target <= 40 ms)", totals["fp32"]["project"]),
                         ("bf16 project", totals["bf16"]["project"]),
                         ("fp32 flatten", totals["fp32"]["flatten"]),
                         ("bf16 flatten", totals["bf16"]["flatten"]),
                         ("fp32 project, BN unfolded", unfolded),
                         ("fp32 project, model.norm=block", block_norm)]:
        print(f"{label.ljust(width)}{nb_fast[0] + net_t[0]:11.2f}{nb_fast[1] + net_t[1]:9.2f}")
    label = "fp32 project, vote decoding (no cube kNN / score head)"
    print(f"{label.ljust(width)}{nb_lean[0] + net_lean[0]:11.2f}{nb_lean[1] + net_lean[1]:9.2f}")
    if shipped:
        for kind, nb_t in (("full", nb_fast), ("lean", shipped["nb"])):
            label = f"fp32 {Path(args.model).name}, " + ("with cube kNN / score head" if kind == "full" else
                                                          "no cube kNN / score head")
            print(f"{label.ljust(width)}{nb_t[0] + shipped[kind][0]:11.2f}{nb_t[1] + shipped[kind][1]:9.2f}")
        print(f"# {Path(args.model).name} decodes with candidates = {shipped['candidates']!r}: icm3d runs it "
              + ("without the cube kNN / score head" if shipped["candidates"] == "votes" else "with them"))
    print(f"{'naive pure torch (cdist/topk + textbook net)'.ljust(width)}{nb_naive[0] + naive_net[0]:11.2f}{nb_naive[1] + naive_net[1]:9.2f}")
    print(f"{'decode, oracle-like (target <= 20 ms)'.ljust(width)}{dec[0]:11.2f}{dec[1]:9.2f}")
    print(f"\nminor page faults per fp32 project forward: batch 1 {faults[1]:.0f}, batch 2 {faults[2]:.0f}")
    gflop = network_gflop(nets["fp32"]["project"], feats, nb)
    rate = gflop / (totals["fp32"]["project"][1] / 1000.0)
    host = matmul_gflops(4096, 128, 128, max(r, 20))
    print(f"compute rate: network project fp32 {gflop:.2f} GFLOP of matmuls per block, {rate:.0f} GFLOP/s at its min; "
          f"one 4096x128 @ 128x128 matmul on this host {host:.0f} GFLOP/s (the network at {100 * rate / host:.0f} % of it)")

    if not args.no_memory:
        print(f"\n{'peak memory above set-up, fresh process per row'.ljust(width)}{'MiB':>11}")
        for case in MEMORY_CASES:
            out = subprocess.run([sys.executable, __file__, "--memory-case", case, "--points", str(args.points),
                                  "--threads", str(args.threads)], capture_output=True, text=True)
            value = out.stdout.strip().splitlines()[-1] if out.returncode == 0 and out.stdout.strip() else "failed"
            print(f"{case.ljust(width)}{value:>11}")
    print(f"\n# {load()}")


if __name__ == "__main__":
    main()
