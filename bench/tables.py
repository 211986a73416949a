"""Render the benchmark JSON files of bench/results/ as docs/benchmark-tables.md (markdown).

    .venv/bin/python bench/tables.py

Reads what exists of ``accuracy.json`` (bench/baselines.py), ``speed.json``
(bench/bench_methods.py), ``ablation.json`` (bench/ablation_ns.py) and ``segment.json``
(bench/bench_segment.py); a missing file leaves its section out. bench/run_all.py calls this last.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
OUT = REPO / "docs" / "benchmark-tables.md"


def pct(v) -> str:
    return "–" if v is None else f"{100 * v:.1f}"


def machine() -> str:
    import numpy
    import open3d
    import torch

    cpu = "unknown CPU"
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {os.cpu_count()} cores; Python {platform.python_version()}, torch {torch.__version__}, "
            f"open3d {open3d.__version__}, numpy {numpy.__version__}")


def provenance(path: Path) -> str:
    """When and in which commit ``path`` was last committed (or that it is not committed yet)."""
    import subprocess

    try:
        out = subprocess.run(["git", "log", "-1", "--format=%h %cd", "--date=format:%Y-%m-%d %H:%M", "--", path.name],
                             cwd=path.parent, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        out = ""
    if not out:
        return "not in a git commit yet"
    commit, when = out.split(" ", 1)
    return f"last committed {when} (commit {commit}); it holds what that version measured"


# A model name that later passed to another model: results committed before the date mean the
# model now kept under the new name (the default model became the centroid head on that day).
RENAMED = (("2026-12-21", "indoor-synthetic", "indoor-synthetic-v1"),)


def committed_on(path: Path) -> str | None:
    """The date (YYYY-MM-DD) ``path`` was last committed, or None (also when it has changed since:
    then it holds a newer run)."""
    import subprocess

    def git(*args: str) -> str:
        return subprocess.run(["git", *args, "--", path.name], cwd=path.parent, capture_output=True, text=True,
                              timeout=10).stdout.strip()

    try:
        if git("status", "--porcelain"):
            return None
        out = git("log", "-1", "--format=%cd", "--date=format:%Y-%m-%d")
    except (OSError, subprocess.SubprocessError):
        return None
    return out or None


def with_models_of_then(lines: list[str], committed: str | None) -> list[str]:
    """``lines`` with each model name that has since passed to another model replaced by the name
    that model has now, for results committed before the change."""
    import re

    for date, old, new in RENAMED:
        if committed is not None and committed < date:
            pattern = re.compile(rf"(?<![\w-]){re.escape(old)}(?![\w.-])")
            lines = [pattern.sub(new, line) for line in lines]
    return lines


def load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def accuracy_section(acc: dict) -> list[str]:
    lines = ["## Accuracy: ICM-3D and the baselines", "",
             "Command: `.venv/bin/python bench/baselines.py --models ...` (see bench/run_all.py). "
             "Class-agnostic instance metrics (%), wall/floor/ceiling excluded; per-class ScanNet mAP / AP50 "
             "and S3DIS-style mCov / mPrec / mRec for the learned methods (the classical one has no classes).", ""]
    titles = {"synthetic": "Held-out synthetic rooms (seed 9000, 4 rooms of 200k points)",
              "scannet": "ScanNet v2 validation rooms scene0006 + scene0007 (4 scans of 50k points)"}
    for name, block in acc.items():
        lines += [f"### {titles.get(name, name)}", "",
                  "| method | AP | AP50 | AP25 | mCov | mWCov | mPrec | mRec | class mAP | class AP50 | class mCov | class mPrec | class mRec | s / scan |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for method, r in block["rows"].items():
            learned = not method.startswith("classical")
            cls = [pct(r["mAP"]), pct(r["classAP50"]), pct(r["s3dis_mCov"]), pct(r["s3dis_mPrec"]), pct(r["s3dis_mRec"])] if learned else ["–"] * 5
            lines.append(f"| {method} | " + " | ".join(pct(r[k]) for k in ("AP", "AP50", "AP25", "mCov", "mWCov", "mPrec", "mRec"))
                         + " | " + " | ".join(cls) + f" | {r['seconds_per_scan']:.1f} |")
        best = block["tuning"]["best"]
        grid = block["tuning"]["grid"]
        lines += ["", f"Classical tuning ({len(grid)} settings, best by class-agnostic AP50 on the tuning scans): "
                  f"plane share {best['plane_min_fraction']}, eps {best['eps']} m, min_points {best['min_points']} "
                  f"(voxel {best['voxel_size']} m, plane distance {best['plane_distance']} m).", "",
                  "<details><summary>tuning grid</summary>", "", "| plane share | eps | min_points | AP50 | mCov |", "|---|---|---|---|---|"]
        lines += [f"| {g['plane_min_fraction']} | {g['eps']} | {g['min_points']} | {pct(g['AP50'])} | {pct(g['mCov'])} |" for g in grid]
        lines += ["", "</details>", ""]
    return lines


def speed_section(speed: dict) -> list[str]:
    rows = speed["rows"]
    lines = ["## Speed and memory per method (same run)", "",
             f"Command: `.venv/bin/python bench/bench_methods.py --threads {speed['threads']}` — {speed['rooms']} held-out "
             "synthetic rooms of 200k points after one warm-up room, each method in a fresh process; per-block "
             "times are means over the 1 m blocks of 4096 points the segment pipeline cuts. "
             f"Load average after the run: {speed['load_after']:.2f}.", "",
             "| method | blocks / scan | neighbourhoods (ms / block) | network (ms / block) | decode (ms / block) | seconds / scan | peak memory (GB) |",
             "|---|---|---|---|---|---|---|"]
    for method, r in rows.items():
        if "network_ms_per_block" in r:
            lines.append(f"| {method} | {r['blocks_per_scan']:.0f} | {r['neighbourhoods_ms_per_block']:.1f} | {r['network_ms_per_block']:.1f} | "
                         f"{r['decode_ms_per_block']:.1f} | {r['seconds_per_scan']:.1f} | {r['peak_gb']:.2f} |")
        else:
            lines.append(f"| {method} | – | – | – | – | {r['seconds_per_scan']:.1f} | {r['peak_gb']:.2f} |")
    icm = [r for r in rows.values() if r.get("paradigm") == "project"]
    emb = [r for r in rows.values() if r.get("paradigm") == "embed"]
    if icm and emb:
        ratio = emb[0]["decode_ms_per_block"] / max(icm[0]["decode_ms_per_block"], 1e-9)
        lines += ["", f"Decode: mean-shift of the embed baseline takes **{ratio:.1f}x** the time of ICM-3D's direct decode "
                  "per block in this run (the paper reports ICM-3D 17x faster than ASIS overall; here the network "
                  "and neighbourhoods are shared costs)."]
    return lines + [""]


def ablation_section(abl: dict) -> list[str]:
    lines = ["## Ablations: Ns and project vs flatten (small scale)", "",
             "Command: `.venv/bin/python bench/ablation_ns.py`.", "",
             "Cube overlap rate: cubes holding more than one instance centroid / cubes holding at least one, over "
             "the 1 m blocks of the scans (wall, floor, ceiling are no instances).", "",
             "| data | " + " | ".join(f"Ns = {ns}" for ns in next(iter(abl["overlap"].values()))) + " |",
             "|---|" + "---|" * len(next(iter(abl["overlap"].values())))]
    for data, rates in abl["overlap"].items():
        lines.append(f"| {data} | " + " | ".join(f"{100 * r['overlap_rate']:.2f} % ({r['shared_cubes']}/{r['occupied_cubes']})"
                                                 for r in rates.values()) + " |")
    if abl.get("accuracy"):
        lines += ["", "Accuracy on the 4 held-out synthetic rooms (class-agnostic %), each run 400 steps from "
                  "models/indoor-synthetic-v1 with a fresh category head (configs/ablation-ns.toml):", "",
                  "| run | paradigm | Ns | AP | AP50 | AP25 | mCov | mPrec | mRec | training (min) |", "|---|---|---|---|---|---|---|---|---|---|"]
        for name, r in abl["accuracy"].items():
            lines.append(f"| {name} | {r['paradigm']} | {r['Ns']} | " + " | ".join(pct(r[k]) for k in ("AP", "AP50", "AP25", "mCov", "mPrec", "mRec"))
                         + f" | {r['train_minutes']} |")
    return lines + [""]


def segment_section(seg: dict) -> list[str]:
    lines = ["## Whole scans: scaling over scan size", "",
             f"Command: `.venv/bin/python bench/bench_segment.py --threads {seg['threads']} --json ... --png docs/segment-scaling.png` "
             f"(model {Path(seg['model']).name}).", "", "![scaling](segment-scaling.png)", "",
             "| series | points | network points | blocks | seconds (read to written) | wall (s) | peak (GB) | block worker peak (GB) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in seg["rows"]:
        lines.append(f"| {r['series']} | {r['points']:,} | {r['network_points']:,} | {r['blocks']} | {r['file_s']:.1f} | "
                     f"{r['wall_s']:.1f} | {r['peak_gb']:.2f} | {r.get('helper_peak_gb', 0.0):.2f} |")
    return lines + [""]


def main() -> None:
    lines = ["# Benchmark tables (generated)", "",
             f"Generated by `bench/tables.py` on {time.strftime('%Y-%m-%d')} from bench/results/*.json; "
             "regenerate everything with `.venv/bin/python bench/run_all.py`. Discussion: docs/BENCHMARKS.md.", "",
             f"Machine: {machine()}.", ""]
    for name, section in (("accuracy", accuracy_section), ("speed", speed_section), ("ablation", ablation_section),
                          ("segment", segment_section)):
        data = load(name)
        if data is not None:
            part = with_models_of_then(section(data), committed_on(RESULTS / f"{name}.json"))
            # sections come from separate runs, possibly of different versions: say which
            part[1:1] = ["", f"Results file `bench/results/{name}.json`: {provenance(RESULTS / f'{name}.json')}."]
            lines += part
    OUT.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
