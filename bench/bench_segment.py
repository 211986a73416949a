"""Benchmark of ``icm3d segment`` end to end: seconds and peak memory per scan.

    .venv/bin/python bench/bench_segment.py [--sizes 0.25,1,4,10] [--areas 16,36,64,100]
        [--density 20000] [--model PATH] [--threads N] [--json OUT.json] [--png OUT.png]

Two series of synthetic indoor scans (``data.synthetic.generate_scan("indoor", ...)``):

- *dense*: one room of 48 m² (the generator's rooms are square: 6.93 m x 6.93 m, the area of
  8 m x 6 m) scanned with ``--sizes`` million points, so only the density grows;
- *area*: rooms of ``--areas`` square metres at ``--density`` points per square metre of floor.

Each scan is written to a PLY first (not timed); then ``icm3d --quiet segment SCAN -m MODEL``
runs in a fresh process (``--threads`` passed on: on a busy machine ``--threads 1`` is much
faster, as torch's threads otherwise wait on each other). ``wall`` is that process's whole life (Python and torch start-up
included), ``file`` is the time from reading the scan to its outputs written (the JSON's
``timings.total``), ``windows`` the wall time of its blocks through network and decoder (the
seconds of ``network`` and ``neighbourhoods`` are summed over the block workers, if any),
``peak`` the process's maximum resident memory and ``helper peak`` its largest block worker's
(including the pages it shares with the main process). The model is ``--model``, else
``models/indoor-synthetic``, else an untrained network of the default architecture (PointNet++,
4096 points per block; it finds no instances, so decoding and merging cost less than with a
trained model). ``--json`` writes the rows, ``--png`` plots seconds and peak memory over scan size.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOM_48 = (6.93, 6.93)


def default_model(folder: Path) -> Path:
    shipped = REPO / "models" / "indoor-synthetic"
    if shipped.is_dir():
        return shipped
    import torch

    from icm3d_cli.data.classes import INDOOR_CLASSES
    from icm3d_cli.model.checkpoint import save_model
    from icm3d_cli.model.config import ModelConfig
    from icm3d_cli.model.network import build_network

    config = ModelConfig(num_classes=len(INDOOR_CLASSES), class_names=INDOOR_CLASSES)
    torch.manual_seed(0)
    return save_model(folder / "untrained-default", build_network(config), config, {"note": "benchmark"})


# The CLI in a fresh interpreter that writes its own peak memory (VmHWM: the high-water mark of
# this process's address space, which starts afresh at exec; getrusage's maxrss would include
# the benchmark process's own memory at fork time) and the largest of its block workers' maxrss
# (forked from the CLI after the model loaded, so it counts the pages they share with it: an
# upper bound of what they add). The CLI ends with os._exit once torch is loaded, so the wrapper
# writes them from there (or at exit, for runs that never load torch).
PEAK_WRAPPER = """
import atexit, os, resource, sys
def peak():
    with open('/proc/self/status') as f:
        kb = next(line.split()[1] for line in f if line.startswith('VmHWM'))
    helpers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    with open(os.environ['ICM3D_BENCH_PEAK'], 'w') as f:
        f.write(f"{kb} {helpers}")
atexit.register(peak)
real_exit = os._exit
def fast_exit(code):
    peak()
    real_exit(code)
os._exit = fast_exit
sys.argv = ['icm3d'] + sys.argv[1:]
from icm3d_cli.cli.app import main
main()
"""


def run_case(scan_path: Path, model: Path, out: Path, threads: int | None, extra: list[str]) -> dict:
    peak_file = out.parent / "peak.txt"
    cmd = [sys.executable, "-c", PEAK_WRAPPER, "--quiet", *(["--threads", str(threads)] if threads else []),
           "segment", str(scan_path), "-m", str(model), "-o", str(out), "--overwrite", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stderr=subprocess.PIPE, env=os.environ | {"ICM3D_BENCH_PEAK": str(peak_file)})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"segment failed: {proc.stderr.decode()}")
    doc = json.loads((out / (scan_path.stem + ".icm3d.json")).read_text())
    main_kb, helpers_kb = (int(v) for v in peak_file.read_text().split())
    return {"wall": wall, "peak_gb": main_kb / 2**20, "helper_peak_gb": helpers_kb / 2**20, "doc": doc}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="0.25,1,4,10", help="million points of the 48 m² room")
    parser.add_argument("--areas", default="16,36,64,100", help="room areas in m² (square rooms)")
    parser.add_argument("--density", type=float, default=20000.0, help="points per m² of floor for --areas")
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--segment-args", default="", help="more options for icm3d segment, e.g. '--voxel-size 0.03'")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    parser.add_argument("--png", type=Path, default=None, help="also plot seconds and memory over scan size")
    args = parser.parse_args()

    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.io import write_scan

    cases = [("dense", ROOM_48, int(float(s) * 1e6)) for s in args.sizes.split(",") if s]
    cases += [("area", (float(a) ** 0.5,) * 2, int(float(a) * args.density)) for a in args.areas.split(",") if a]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        model = args.model or default_model(tmp_path)
        print(f"model: {model}; threads: {args.threads or 'default'}; segment options: {args.segment_args or '-'}; "
              f"load: {os.getloadavg()[0]:.2f}")
        print("| series | room (m) | points | network points | blocks | file (s) | wall (s) | windows (s) | "
              "network (s, summed) | neighbourhoods (s, summed) | helper samples | peak (GB) | helper peak (GB) |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for series, size, n in cases:
            scan = generate_scan("indoor", 0, 0, num_points=n, room_size=(size[0], size[1]))
            path = tmp_path / f"{series}-{n}.ply"
            write_scan(path, scan, overwrite=True)
            del scan
            result = run_case(path, model, tmp_path / "out", args.threads, args.segment_args.split())
            doc = result["doc"]
            t = doc["timings"]
            print(f"| {series} | {size[0]:.2f} x {size[1]:.2f} | {doc['num_points']:,} | {doc['num_network_points']:,} | "
                  f"{doc['num_blocks']} | {t['total']:.1f} | {result['wall']:.1f} | {t['windows']:.1f} | "
                  f"{t['network']:.1f} | {t['neighbourhoods']:.1f} | {t.get('helper_samples', 0):.0f} | "
                  f"{result['peak_gb']:.2f} | {result['helper_peak_gb']:.2f} |", flush=True)
            rows.append({"series": series, "room_m": list(size), "points": doc["num_points"],
                         "network_points": doc["num_network_points"], "blocks": doc["num_blocks"],
                         "file_s": t["total"], "wall_s": result["wall"], "windows_s": t["windows"],
                         "network_s": t["network"], "neighbourhoods_s": t["neighbourhoods"],
                         "helper_samples": t.get("helper_samples", 0), "peak_gb": result["peak_gb"],
                         "helper_peak_gb": result["helper_peak_gb"]})
            path.unlink()
        print(f"load after: {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"model": str(model), "threads": args.threads, "rows": rows}, indent=1))
    if args.png:
        plot_scaling(rows, args.png)


def plot_scaling(rows: list[dict], path: Path) -> None:
    """Seconds and peak memory against points (dense series) and against area (area series)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for series, marker in (("dense", "o"), ("area", "s")):
        pts = [r for r in rows if r["series"] == series]
        if not pts:
            continue
        x = [r["points"] / 1e6 for r in pts]
        label = "one 48 m² room, denser" if series == "dense" else "larger rooms, same density"
        axes[0].plot(x, [r["file_s"] for r in pts], marker=marker, label=label)
        axes[1].plot(x, [r["peak_gb"] + r.get("helper_peak_gb", 0) for r in pts], marker=marker, label=label)
    axes[0].set(xlabel="million points", ylabel="seconds (read to written)", title="icm3d segment: time")
    axes[1].set(xlabel="million points", ylabel="peak memory (GB, with block workers)", title="icm3d segment: memory")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
