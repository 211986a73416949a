"""Accuracy of ICM-3D next to its baselines on the same scans (the benchmarks issue, part 1).

    .venv/bin/python bench/baselines.py [--models indoor-synthetic,runs/bench-embed/checkpoints/last,...]
        [--json bench/results/accuracy.json]

Test data (never used for training or tuning):

- ``synthetic``: 4 held-out synthetic indoor rooms (synthetic seed 9000);
- ``scannet``: the ScanNet v2 validation rooms scene0006 and scene0007 (4 scans) of
  ../shared/data/scannet50k (skipped with a message where that folder is absent). scannet-dev's
  training validated on them; it is shipped from its *last* checkpoint, so they chose nothing;
- ``tabletop`` (only with ``--datasets``): 8 held-out synthetic tabletop scenes (synthetic seed
  9000), the classical baseline at tabletop scale (5 mm voxels, 1 cm plane distance, small
  ``eps``) tuned on 4 scenes of seed 1.

Methods: the classical baseline (``baselines.classical``: RANSAC planes + DBSCAN), with ``eps``,
``min_points`` and the plane share tuned by grid search on class-agnostic AP50 of *tuning* scans
(synthetic seed 1, 2 rooms; ScanNet rooms 0000-0005, the training rooms of scannet-dev), and
every model folder given, run through ``pipeline.evaluate.evaluate_model`` (segment + the
evaluate metrics). A model runs on the datasets whose class list is its own; models with the
synthetic indoor classes also run on the ScanNet rows, their classes mapped onto ScanNet's 20.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from icm3d_cli.baselines.classical import ClassicalSettings

REPO = Path(__file__).resolve().parents[1]
SCANNET = REPO.parent / "shared" / "data" / "scannet50k"
METRICS = ("AP", "AP50", "AP25", "mCov", "mWCov", "mPrec", "mRec")

# (spec, synthetic seed, rooms) of the test and tuning scans per dataset
DATASETS = {
    "synthetic": {"test": ("synthetic:indoor:4", 9000, None), "tune": ("synthetic:indoor:2", 1, None)},
    "scannet": {"test": (f"scannet:{SCANNET}", 0, ["scene0006", "scene0007"]),
                "tune": (f"scannet:{SCANNET}", 0, [f"scene000{i}" for i in range(6)])},
    "tabletop": {"test": ("synthetic:tabletop:8", 9000, None), "tune": ("synthetic:tabletop:4", 1, None)},
}
DEFAULT_DATASETS = ("synthetic", "scannet")
# the classical grid: plane share x DBSCAN eps x DBSCAN min_points
GRID = {"plane_min_fraction": (0.02, 0.05, 0.1), "eps": (0.03, 0.05, 0.08, 0.12, 0.2), "min_points": (5, 20)}
# tabletop scale: objects of 5-30 cm on a table, a few millimetres apart
TABLETOP_SETTINGS = ClassicalSettings(voxel_size=0.005, plane_distance=0.01, min_instance_points=20)
TABLETOP_GRID = {"plane_min_fraction": (0.05, 0.1, 0.2, 0.3), "eps": (0.008, 0.012, 0.02, 0.03, 0.05), "min_points": (5, 20)}
CLASSICAL = {"tabletop": (TABLETOP_SETTINGS, TABLETOP_GRID)}  # (base settings, grid); else the defaults


def available(name: str) -> bool:
    return name != "scannet" or SCANNET.is_dir()


def scans(spec: str, seed: int, rooms: list[str] | None):
    from icm3d_cli.data.datasets import open_dataset

    data = open_dataset(spec, seed=seed)
    return data, list(data.scenes_in(rooms or ()))


def score_classical(prepared, truths, data, settings) -> dict:
    from icm3d_cli.baselines.classical import cluster
    from icm3d_cli.metrics import EvalScan, evaluate

    evals = []
    for prep, (name, inst, sem) in zip(prepared, truths):
        pred, score = cluster(prep, settings)
        evals.append(EvalScan(inst, sem, pred, np.full(len(pred), -1), score, name=name))
    return evaluate(evals, list(data.class_names), [c for c in data.class_names if c in data.stuff])


def load_classical(spec, seed, rooms, settings_by_planes):
    """Scans thinned and stripped of planes once per plane setting, and their ground truth."""
    from icm3d_cli.baselines.classical import prepare

    data, refs = scans(spec, seed, rooms)
    loaded = [ref.load() for ref in refs]
    truths = [(ref.name, s.instance, s.semantic) for ref, s in zip(refs, loaded)]
    prepared = {key: [prepare(s.xyz, st) for s in loaded] for key, st in settings_by_planes.items()}
    return data, truths, prepared


def tune_classical(name: str, log=print):
    """Grid search on the tuning scans; returns (best settings, rows of the grid)."""
    spec, seed, rooms = DATASETS[name]["tune"]
    base, grid = CLASSICAL.get(name, (ClassicalSettings(), GRID))
    planes = {f: replace(base, plane_min_fraction=f) for f in grid["plane_min_fraction"]}
    data, truths, prepared = load_classical(spec, seed, rooms, planes)
    rows, best = [], None
    for f, eps, mp in itertools.product(grid["plane_min_fraction"], grid["eps"], grid["min_points"]):
        settings = replace(base, plane_min_fraction=f, eps=eps, min_points=mp)
        ag = score_classical(prepared[f], truths, data, settings)["class_agnostic"]
        rows.append({"plane_min_fraction": f, "eps": eps, "min_points": mp, "AP50": ag["AP50"], "mCov": ag["mCov"]})
        if best is None or (ag["AP50"] or 0) > (best[1] or 0):
            best = (settings, ag["AP50"])
    log(f"classical tuned on {name} ({len(truths)} scans): {asdict(best[0])}")
    return best[0], rows


def eval_classical(name: str, settings) -> dict:
    spec, seed, rooms = DATASETS[name]["test"]
    t0 = time.perf_counter()
    data, truths, prepared = load_classical(spec, seed, rooms, {0: settings})
    result = score_classical(prepared[0], truths, data, settings)
    result["seconds_per_scan"] = (time.perf_counter() - t0) / len(truths)
    return result


def eval_model(path: str, name: str) -> dict | None:
    """The model's metrics on the test scans of ``name``; None where its classes are not the
    dataset's (and are not the synthetic indoor ones on ScanNet, which are mapped)."""
    from icm3d_cli.data.classes import INDOOR_CLASSES, INDOOR_TO_SCANNET20
    from icm3d_cli.data.datasets import open_dataset
    from icm3d_cli.pipeline.evaluate import evaluate_model
    from icm3d_cli.pipeline.models import open_model

    model = open_model(path)
    spec, seed, rooms = DATASETS[name]["test"]
    classes = tuple(model.class_names)
    mapping = INDOOR_TO_SCANNET20 if name == "scannet" and classes == INDOOR_CLASSES else None
    if mapping is None and classes != tuple(open_dataset(spec, seed=seed).class_names):
        return None
    t0 = time.perf_counter()
    result = evaluate_model(model, spec, "all", seed, rooms, mapping)
    result["seconds_per_scan"] = (time.perf_counter() - t0) / len(result["data"]["scans"])
    return result


def summary(result: dict) -> dict:
    ag = result["class_agnostic"]
    row = {k: ag[k] for k in METRICS}
    row.update(mAP=result["scannet"]["mAP"], classAP50=result["scannet"]["AP50"], s3dis_mCov=result["s3dis"]["mCov"],
               s3dis_mPrec=result["s3dis"]["mPrec"], s3dis_mRec=result["s3dis"]["mRec"],
               seconds_per_scan=round(result["seconds_per_scan"], 2))
    return row


def run(models: list[tuple[str, str]], log=print, datasets=DEFAULT_DATASETS) -> dict:
    """``models``: (label, model folder). Returns {dataset: {"tuning": ..., "rows": {method: metrics}}}."""
    out: dict = {}
    for name in datasets:
        if not available(name):
            log(f"{name}: {SCANNET} is absent; skipped")
            continue
        settings, grid = tune_classical(name, log)
        rows = {"classical (RANSAC + DBSCAN)": summary(eval_classical(name, settings))}
        for label, path in models:
            result = eval_model(path, name)
            if result is not None:
                rows[label] = summary(result)
                log(f"{name}: {label}: AP50 {rows[label]['AP50']}")
        out[name] = {"tuning": {"best": asdict(settings), "grid": grid}, "rows": rows}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="ICM-3D project=models/indoor-synthetic",
                    help="comma-separated LABEL=FOLDER pairs")
    ap.add_argument("--datasets", default=",".join(DEFAULT_DATASETS), help=f"comma-separated, of {', '.join(DATASETS)}")
    ap.add_argument("--json", default=str(REPO / "bench" / "results" / "accuracy.json"))
    args = ap.parse_args()
    models = [tuple(m.split("=", 1)) for m in args.models.split(",") if m]
    datasets = [d for d in args.datasets.split(",") if d]
    unknown = sorted(set(datasets) - set(DATASETS))
    if unknown:
        ap.error(f"unknown dataset(s) {', '.join(unknown)}; expected {', '.join(DATASETS)}")
    result = run(models, log=lambda m: print(m, file=sys.stderr, flush=True), datasets=datasets)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1), encoding="utf-8")
    print(json.dumps({k: v["rows"] for k, v in result.items()}, indent=1))


if __name__ == "__main__":
    main()
