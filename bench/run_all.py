"""Regenerate every benchmark table and plot of the benchmarks issue, in order.

    .venv/bin/python bench/run_all.py [--skip-train] [--only accuracy,speed,ablation,segment]

1. Train what the comparison needs and is missing (a finished run is kept):
   ``runs/bench-embed`` — the embed-and-cluster baseline with the same data, network, steps
   and optimiser as models/indoor-synthetic (``configs/indoor-synthetic.toml --steps 3000
   --set model.paradigm="embed" --set data.stuff_as_instances=true``: as in ASIS, walls and
   floors are instances too, since its decoder clusters every point); the ablation runs
   (bench/ablation_ns.py).
2. ``accuracy``: bench/baselines.py with ICM-3D project (models/indoor-synthetic), the embed
   baseline and models/scannet-dev where present.
3. ``speed``: bench/bench_methods.py for the same methods (1 thread each).
4. ``ablation``: bench/ablation_ns.py (overlap rates + accuracy per Ns / paradigm).
5. ``segment``: bench/bench_segment.py --threads 1 (scaling plot docs/segment-scaling.png).
6. bench/tables.py -> docs/benchmark-tables.md.

Training takes hours on a 2-core CPU (the embed baseline about one, the ablation runs about ten
minutes each); the rest takes about half an hour. Run it on an otherwise idle machine: speed
figures measured under load are not comparable.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
ICM3D = str(Path(PY).parent / "icm3d")
RESULTS = REPO / "bench" / "results"
EMBED_RUN = REPO / "runs" / "bench-embed"


def methods(with_scannet: bool = True) -> str:
    """LABEL=FOLDER pairs of the learned methods whose model folders exist."""
    pairs = [("ICM-3D project (indoor-synthetic)", REPO / "models" / "indoor-synthetic"),
             ("embed + mean-shift (same budget)", EMBED_RUN / "checkpoints" / "last")]
    if with_scannet:
        pairs.append(("ICM-3D project (scannet-dev)", REPO / "models" / "scannet-dev"))
    missing = [label for label, folder in pairs if not (folder / "config.json").is_file()]
    if missing:
        print(f"left out (no model folder): {', '.join(missing)}", file=sys.stderr)
    return ",".join(f"{label}={folder}" for label, folder in pairs if (folder / "config.json").is_file())


def step(cmd: list[str]) -> None:
    print("$ " + " ".join(cmd), flush=True)
    env = os.environ | {"OMP_WAIT_POLICY": "PASSIVE"}
    subprocess.run(cmd, check=True, cwd=REPO, env=env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--only", default="accuracy,speed,ablation,segment")
    args = ap.parse_args()
    only = set(args.only.split(","))
    if not args.skip_train and not (EMBED_RUN / "checkpoints" / "last").is_dir():
        step([ICM3D, "--quiet", "train", "-c", "configs/indoor-synthetic.toml", "-o", str(EMBED_RUN), "--steps", "3000",
              "--set", 'model.paradigm="embed"', "--set", "data.stuff_as_instances=true"])
    if "accuracy" in only:
        step([PY, "bench/baselines.py", "--models", methods(), "--json", str(RESULTS / "accuracy.json")])
    if "speed" in only:
        step([PY, "bench/bench_methods.py", "--models", methods(with_scannet=False), "--threads", "1", "--json", str(RESULTS / "speed.json")])
    if "ablation" in only:
        step([PY, "bench/ablation_ns.py", *(["--skip-train"] if args.skip_train else []), "--json", str(RESULTS / "ablation.json")])
    if "segment" in only:
        step([PY, "bench/bench_segment.py", "--threads", "1", "--json", str(RESULTS / "segment.json"),
              "--png", str(REPO / "docs" / "segment-scaling.png")])
    step([PY, "bench/tables.py"])


if __name__ == "__main__":
    main()
