"""Speed and memory of ICM-3D and its baselines on the same scans, measured in one run.

    .venv/bin/python bench/bench_methods.py [--models LABEL=FOLDER,...] [--rooms 2] [--threads 1]
        [--classical-json bench/results/accuracy.json] [--json bench/results/speed.json]

Each method segments the same held-out synthetic indoor rooms (synthetic seed 9000, 200k points
each) in a fresh process (so its peak memory, VmHWM, is its own), after one warm-up room that is
not timed. For the learned methods the segment pipeline's own stage timings give, per 1 m block of
4096 points: neighbourhoods (FPS, ball query, 3-NN, cube kNN), network, decode (ICM-3D: cube
scores -> masks -> NMS; embed baseline: mean-shift of the embeddings), and whole-scan seconds.
The classical baseline (RANSAC + DBSCAN) has no blocks: whole-scan seconds only, with the
settings tuned by bench/baselines.py when its JSON is there. Ratios are within this one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def peak_gb() -> float:
    with open("/proc/self/status") as f:
        kb = next(line.split()[1] for line in f if line.startswith("VmHWM"))
    return int(kb) / 2**20


def rooms(count: int):
    from icm3d_cli.data.synthetic import generate_scan

    return [generate_scan("indoor", 9000, i) for i in range(count + 1)]  # room 0 warms up


def one_model(folder: str, count: int, threads: int) -> dict:
    import torch

    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import segment_scan

    torch.set_num_threads(threads)
    model = open_model(folder)
    scans = rooms(count)
    segment_scan(scans[0], model)
    total = {"neighbourhoods": 0.0, "network": 0.0, "decode": 0.0, "merge": 0.0, "blocks": 0.0}
    seconds = 0.0
    for scan in scans[1:]:
        t0 = time.perf_counter()
        _, timings = segment_scan(scan, model)
        seconds += time.perf_counter() - t0
        for k in total:
            total[k] += timings[k]
    blocks = max(total["blocks"], 1)
    return {"paradigm": model.config.paradigm, "blocks_per_scan": total["blocks"] / count,
            **{f"{k}_ms_per_block": 1000 * total[k] / blocks for k in ("neighbourhoods", "network", "decode")},
            "merge_s_per_scan": total["merge"] / count, "seconds_per_scan": seconds / count, "peak_gb": peak_gb()}


def one_classical(settings_json: str, count: int) -> dict:
    from dataclasses import replace

    from icm3d_cli.baselines.classical import ClassicalSettings, segment_classical

    settings = ClassicalSettings()
    if settings_json and Path(settings_json).is_file():
        tuned = json.loads(Path(settings_json).read_text())["synthetic"]["tuning"]["best"]
        settings = replace(settings, **tuned)
    scans = rooms(count)
    segment_classical(scans[0].xyz, settings)
    t0 = time.perf_counter()
    for scan in scans[1:]:
        segment_classical(scan.xyz, settings)
    return {"paradigm": "classical", "seconds_per_scan": (time.perf_counter() - t0) / count, "peak_gb": peak_gb()}


def run_one(method: str, args) -> dict:
    cmd = [sys.executable, __file__, "--one", method, "--rooms", str(args.rooms), "--threads", str(args.threads),
           "--classical-json", args.classical_json]
    env = os.environ | {"OMP_NUM_THREADS": str(args.threads), "OMP_WAIT_POLICY": "PASSIVE"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"{method}: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="ICM-3D project=models/indoor-synthetic")
    ap.add_argument("--rooms", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--classical-json", default=str(REPO / "bench" / "results" / "accuracy.json"))
    ap.add_argument("--json", default=str(REPO / "bench" / "results" / "speed.json"))
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        out = one_classical(args.classical_json, args.rooms) if args.one == "classical" else one_model(args.one, args.rooms, args.threads)
        print(json.dumps(out))
        return
    rows = {}
    for pair in [m for m in args.models.split(",") if m]:
        label, folder = pair.split("=", 1)
        rows[label] = run_one(folder, args)
        print(label, rows[label], file=sys.stderr, flush=True)
    rows["classical (RANSAC + DBSCAN)"] = run_one("classical", args)
    result = {"rooms": args.rooms, "threads": args.threads, "load_after": os.getloadavg()[0], "rows": rows}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1), encoding="utf-8")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
