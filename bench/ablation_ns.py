"""The seed paper's ablations at a small scale: the grid resolution ``Ns`` and project vs flatten.

    .venv/bin/python bench/ablation_ns.py [--ns 8,14,20,28] [--flatten 8] [--parallel 2]
        [--skip-train] [--json bench/results/ablation.json]

Two parts:

1. *Cube overlap rate* (data only, no network): the 1 m blocks that ``icm3d segment`` cuts from 8
   synthetic training rooms (seed 0) and from the 17 ScanNet scans of ../shared/data/scannet50k
   (where present), their instances as training sees them (wall, floor and
   ceiling are no instances); per block, each instance's centroid cube on the ``Ns``-grid of the
   block's points. Rate = cubes holding more than one instance centroid / cubes holding at least
   one. Two instances in one cube share one category, so ICM-3D cannot tell them apart.
2. *Accuracy*: one training run per setting (``configs/ablation-ns.toml``: 400 steps from the
   backbone, score and semantic heads of models/indoor-synthetic with a fresh category head,
   differing only in ``--set model.num_cubes`` / ``model.paradigm``), evaluated on the 4 held-out
   synthetic rooms (seed 9000). Runs go to ``runs/bench-ns<Ns>`` / ``runs/bench-flatten<Ns>``;
   a finished run is not trained again (delete it to redo).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "ablation-ns.toml"
SCANNET = REPO.parent / "shared" / "data" / "scannet50k"
ICM3D = Path(sys.executable).parent / "icm3d"


def block_centroid_cubes(xyz: np.ndarray, instance: np.ndarray, num_cubes: int) -> np.ndarray:
    """Flat centroid cube of every instance (label > 0) of one block, on the grid of its points."""
    from icm3d_cli.model.grid import cube_grid, cube_index, flat_index

    ids, inverse = np.unique(instance[instance > 0], return_inverse=True)
    if len(ids) == 0:
        return np.zeros(0, np.int64)
    pts = xyz[instance > 0].astype(np.float64)
    counts = np.bincount(inverse).astype(np.float64)
    centroid = np.stack([np.bincount(inverse, weights=pts[:, a]) for a in range(3)], 1) / counts[:, None]
    grid_min, size = cube_grid(xyz, num_cubes)
    return flat_index(cube_index(centroid, grid_min, size, num_cubes), num_cubes)


def overlap_rates(ns_values: list[int], spec: str = "synthetic:indoor:8") -> dict[int, dict[str, float]]:
    from icm3d_cli.data.blocks import BlockConfig, tile
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.pipeline.train_data import training_scan

    data = open_dataset(spec, seed=0)
    tally = {ns: [0, 0, 0] for ns in ns_values}  # occupied cubes, shared cubes, blocks with instances
    for ref in data.scenes:
        scan = training_scan(ref.load(), data.stuff, False)
        tiling = tile(scan, BlockConfig(), seed=0)
        for i in range(len(tiling)):
            n = int(tiling.num_valid[i])
            idx = tiling.rows(i, i + 1, n)[0]
            xyz, inst = scan.xyz[idx], scan.instance[idx]
            if not (inst > 0).any():
                continue
            for ns in ns_values:
                _, per_cube = np.unique(block_centroid_cubes(xyz, inst, ns), return_counts=True)
                tally[ns][0] += len(per_cube)
                tally[ns][1] += int((per_cube > 1).sum())
                tally[ns][2] += 1
    return {ns: {"occupied_cubes": t[0], "shared_cubes": t[1], "blocks": t[2], "overlap_rate": t[1] / max(t[0], 1)}
            for ns, t in tally.items()}


def run_name(paradigm: str, ns: int) -> str:
    return f"bench-ns{ns}" if paradigm == "project" else f"bench-{paradigm}{ns}"


def finished(run: Path, steps: int = 400) -> bool:
    config = run / "checkpoints" / "last" / "config.json"
    return config.is_file() and json.loads(config.read_text())["metadata"]["training"]["step"] >= steps


def train_all(settings: list[tuple[str, int]], parallel: int, log=print) -> None:
    queue = [s for s in settings if not finished(REPO / "runs" / run_name(*s))]
    running: list[tuple[subprocess.Popen, str]] = []
    env = os.environ | {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    while queue or running:
        while queue and len(running) < parallel:
            paradigm, ns = queue.pop(0)
            run = REPO / "runs" / run_name(paradigm, ns)
            cmd_resume = ["--resume"] if (run / "checkpoints" / "last").is_dir() else []  # an interrupted run
            cmd = [str(ICM3D), "--quiet", "train", "-c", str(CONFIG), "-o", str(run),
                   "--set", f"model.num_cubes={ns}", "--set", f'model.paradigm="{paradigm}"', *cmd_resume]
            log(" ".join(cmd[1:]))
            running.append((subprocess.Popen(cmd, env=env, cwd=REPO), run.name))
        time.sleep(5)
        for proc, name in list(running):
            if proc.poll() is not None:
                running.remove((proc, name))
                if proc.returncode != 0:
                    raise SystemExit(f"{name}: training failed ({proc.returncode})")


def evaluate_all(settings: list[tuple[str, int]]) -> dict[str, dict]:
    from icm3d_cli.pipeline.evaluate import evaluate_model
    from icm3d_cli.pipeline.models import open_model

    out = {}
    for paradigm, ns in settings:
        run = REPO / "runs" / run_name(paradigm, ns)
        result = evaluate_model(open_model(run / "checkpoints" / "last"), "synthetic:indoor:4", "all", 9000)
        meta = json.loads((run / "checkpoints" / "last" / "config.json").read_text())["metadata"]["training"]
        ag = result["class_agnostic"]
        out[run.name] = {"paradigm": paradigm, "Ns": ns, **{k: ag[k] for k in ("AP", "AP50", "AP25", "mCov", "mPrec", "mRec")},
                         "train_minutes": round(meta["seconds"] / 60, 1)}
        print(run.name, out[run.name], file=sys.stderr, flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", default="8,14,20,28")
    ap.add_argument("--flatten", default="8", help="Ns values also trained with the flatten paradigm")
    ap.add_argument("--parallel", type=int, default=2, help="training runs at a time (1 thread each)")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--json", default=str(REPO / "bench" / "results" / "ablation.json"))
    args = ap.parse_args()
    ns_values = [int(x) for x in args.ns.split(",") if x]
    settings = [("project", ns) for ns in ns_values] + [("flatten", int(x)) for x in args.flatten.split(",") if x]
    rates = {"synthetic": overlap_rates(ns_values)}
    if SCANNET.is_dir():
        rates["scannet"] = overlap_rates(ns_values, f"scannet:{SCANNET}")
    print(json.dumps(rates), file=sys.stderr, flush=True)
    if not args.skip_train:
        train_all(settings, args.parallel, log=lambda m: print(m, file=sys.stderr, flush=True))
    accuracy = evaluate_all([s for s in settings if finished(REPO / "runs" / run_name(*s))])
    result = {"overlap": rates, "accuracy": accuracy}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1), encoding="utf-8")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
