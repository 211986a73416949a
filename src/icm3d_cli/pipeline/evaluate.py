"""Evaluating labelled files: pair predictions with ground truth, read them, hand them to metrics.

Pairing: a prediction ``X.icm3d.ply`` (what ``segment`` writes) or ``X.<ext>`` belongs to the
ground truth ``X.<ext>`` — the key is the file name up to ``.icm3d.`` or its suffix. Class names
come from ``--classes`` (one per line, line index = class id) or from the predictions' JSON
summaries (``X.icm3d.json``, key ``classes``), which must agree with each other and with the file.
The ground truth's own class list, where it has one (``classes.txt`` beside it, as ``synth`` and
folder datasets keep it, or an NPZ's ``class_names``), is matched by name: its classes the
predictions never name are added to the evaluated ones (they score as found by nothing).
"""

from __future__ import annotations

import json
import logging
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.io.class_list import CLASS_LIST_NAME, read_class_list
from icm3d_cli.pipeline.batch import OUTPUT_MARKER, expand_inputs

log = logging.getLogger("icm3d")


COLOURED_MARKER = ".colored"  # export --to colored-ply writes X.colored.ply


def scan_key(path: Path, prediction: bool = False) -> str:
    """``room.icm3d.ply`` -> ``room``; ``room.ply`` -> ``room``; a prediction ``room.colored.ply``
    (export's colored-ply) -> ``room`` (ground truth of that name keeps its whole stem)."""
    name = path.name
    if OUTPUT_MARKER in name:
        return name.split(OUTPUT_MARKER)[0]
    stem = path.stem
    if prediction and stem.endswith(COLOURED_MARKER) and stem != COLOURED_MARKER:
        return stem[:-len(COLOURED_MARKER)]
    return stem


def _prediction_files(inputs: Sequence[Path]) -> list[Path]:
    """Folders given as predictions hold ``segment`` outputs: take those (``*.icm3d.*`` clouds)."""
    from icm3d_cli.io import is_point_cloud

    files: list[Path] = []
    for item in inputs:
        if item.is_dir():
            files.extend(p for p in sorted(item.iterdir())
                         if p.is_file() and OUTPUT_MARKER in p.name and is_point_cloud(p))
        else:
            files.extend(expand_inputs([item]))
    return files


def _by_key(kind: str, files: Sequence[Path]) -> dict[str, Path]:
    seen: dict[str, Path] = {}
    for f in files:
        key = scan_key(f, prediction=kind == "prediction")
        if key in seen:
            raise InputError(f"two {kind} files for scan {key!r}: {seen[key]} and {f}")
        seen[key] = f
    return seen


def pair_files(predictions: Sequence[Path], ground_truth: Sequence[Path]) -> list[tuple[Path, Path]]:
    """(prediction, ground truth) pairs in ground-truth order; any file left without a partner,
    or a key given twice, is an :class:`InputError` listing the names."""
    preds = _prediction_files(predictions)
    gts = expand_inputs(ground_truth)
    if not preds:
        raise InputError("no prediction files found")
    if not gts:
        raise InputError("no ground-truth files found")
    by_key = _by_key("prediction", preds)
    gt_by_key = _by_key("ground-truth", gts)
    lonely_pred = sorted(set(by_key) - set(gt_by_key))
    lonely_gt = sorted(set(gt_by_key) - set(by_key))
    if lonely_pred or lonely_gt:
        parts = []
        if lonely_pred:
            parts.append("predictions without ground truth: " + ", ".join(str(by_key[k]) for k in lonely_pred))
        if lonely_gt:
            parts.append("ground truth without predictions: " + ", ".join(str(gt_by_key[k]) for k in lonely_gt))
        raise InputError("; ".join(parts))
    return [(by_key[k], gt_by_key[k]) for k in gt_by_key]


def summary_path(prediction: Path) -> Path:
    return prediction.with_name(scan_key(prediction, prediction=True) + OUTPUT_MARKER + "json")


def classes_from_summaries(predictions: Sequence[Path]) -> list[str] | None:
    """The class list of the predictions' JSON summaries; None if there are none."""
    found: list[str] | None = None
    for pred in predictions:
        path = summary_path(pred)
        if not path.is_file():
            continue
        try:
            classes = json.loads(path.read_text(encoding="utf-8")).get("classes")
        except (json.JSONDecodeError, AttributeError) as e:
            raise InputError(f"malformed summary ({e})", path) from e
        if classes is None:
            continue
        if found is not None and classes != found:
            raise InputError("class list differs from the other predictions' summaries", path)
        found = list(classes)
    return found


def resolve_classes(pairs: Sequence[tuple[Path, Path]], classes_file: Path | None,
                    gt_lists: dict[Path, list[str]] | None = None) -> list[str]:
    """``--classes``, else the predictions' summaries' list, else the ground truth's ``classes.txt``
    (where every ground-truth file has the same one: predictions of another tool, by class id)."""
    from_summaries = classes_from_summaries([p for p, _ in pairs])
    if classes_file is not None:
        names = read_class_list(classes_file)
        if from_summaries is not None and from_summaries != names:
            k = next((i for i, (a, b) in enumerate(zip(names, from_summaries)) if a != b), min(len(names), len(from_summaries)))
            at = (f"class {k} is {names[k]!r} there, {from_summaries[k]!r} in the summaries"
                  if k < min(len(names), len(from_summaries)) else f"{len(names)} classes there, {len(from_summaries)} in the summaries")
            raise InputError(f"--classes disagrees with the class list in the predictions' summaries ({at}); --classes "
                             "names the predictions' classes (a ground truth's classes.txt beside it is matched by name)",
                             classes_file)
        return names
    if from_summaries is None:
        lists = list((gt_lists or {}).values())
        if len(lists) == len(pairs) and lists and all(names == lists[0] for names in lists):
            return list(lists[0])
        raise UsageError("no class list: pass --classes FILE (one class name per line)")
    return from_summaries


def ground_truth_class_lists(pairs: Sequence[tuple[Path, Path]]) -> dict[Path, list[str]]:
    """The ground truth's own class list, for each ground-truth file that has one: an NPZ's
    ``class_names`` (read alone, not the points), else the ``classes.txt`` in its folder."""
    lists: dict[Path, list[str] | None] = {}
    out: dict[Path, list[str]] = {}
    for _, gt in pairs:
        own = npz_class_names(gt)
        if own is None:
            path = gt.parent / CLASS_LIST_NAME
            if path not in lists:
                lists[path] = read_class_list(path) if path.is_file() else None
            own = lists[path]
        if own is not None:
            out[gt] = own
    return out


def npz_class_names(path: Path) -> list[str] | None:
    """An NPZ's ``class_names`` array (what ``icm3d export --to npz`` writes), if it has one."""
    if path.suffix.lower() != ".npz":
        return None
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as archive:
            return [str(n) for n in archive["class_names"].tolist()] if "class_names" in archive.files else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None  # reading the scan itself reports what is wrong with the file


def with_ground_truth_classes(names: list[str], gt_lists: dict[Path, list[str]]) -> list[str]:
    """``names`` and then the ground truth's classes it lacks (warned: nothing predicts them, so
    they score 0 where they hold instances, and the class-agnostic figures count them)."""
    extra = list(dict.fromkeys(n for gt_names in gt_lists.values() for n in gt_names if n not in names))
    differ = sorted({str(p.parent) for p, gt_names in gt_lists.items() if gt_names != names[:len(gt_names)]})
    if differ:
        log.warning("the ground truth's class list (in %s) differs from the predictions': classes matched by name%s",
                    ", ".join(differ), f"; {', '.join(extra)} none of the predictions' classes" if extra else "")
    return names + extra


def classes_by_name(ids, own: Sequence[str], names: Sequence[str]):
    """Class ids of the list ``own`` as ids of ``names`` (by name; -1 where ``names`` lacks the
    class, and for ids outside ``own``: unknown). Pure."""
    import numpy as np

    lut = np.full(len(own) + 1, -1, np.int64)
    for k, name in enumerate(own):
        lut[k] = names.index(name) if name in names else -1
    ids = np.asarray(ids, np.int64)
    return lut[np.where((ids >= 0) & (ids < len(own)), ids, len(own))].astype(np.int32)


def load_pair(prediction: Path, ground_truth: Path, gt_fields: str | None = None,
              names: Sequence[str] | None = None, gt_names: Sequence[str] | None = None):
    """Read one pair into an :class:`~icm3d_cli.metrics.inputs.EvalScan`; the ground truth's
    class ids are moved onto ``names`` by name where it has a class list of its own
    (``gt_names``: :func:`ground_truth_class_lists`)."""
    from icm3d_cli.io import read_scan
    from icm3d_cli.metrics.inputs import EvalScan

    pred = read_scan(prediction)
    gt = read_scan(ground_truth, fields=gt_fields)
    if names is not None and gt_names and list(gt_names) != list(names[:len(gt_names)]) and gt.semantic is not None:
        outside = int(((gt.semantic < -1) | (gt.semantic >= len(gt_names))).sum())
        if outside:
            raise InputError(f"{outside} ground-truth points have class ids beyond its class list's "
                             f"{len(gt_names)} classes", ground_truth)
        gt.semantic = classes_by_name(gt.semantic, gt_names, names)
    if pred.instance is None or pred.semantic is None:
        raise InputError("prediction has no instance/semantic fields", prediction)
    if gt.instance is None or gt.semantic is None:
        raise InputError("ground truth has no instance/semantic fields (name them with --fields)", ground_truth)
    if pred.num_points != gt.num_points:
        raise InputError(f"{pred.num_points} points in the prediction, {gt.num_points} in the ground truth {ground_truth}", prediction)
    score = pred.extra.get("score")
    return EvalScan(
        gt_instance=gt.instance, gt_semantic=gt.semantic,
        pred_instance=pred.instance, pred_semantic=pred.semantic,
        pred_score=score, name=str(prediction),
    )


def iter_pairs(pairs: Sequence[tuple[Path, Path]], gt_fields: str | None = None, names: Sequence[str] | None = None,
               gt_lists: dict[Path, list[str]] | None = None) -> Iterator:
    for pred, gt in pairs:
        yield load_pair(pred, gt, gt_fields, names, (gt_lists or {}).get(gt))


def class_lut(model_classes: list[str], target: list[str], mapping: dict | None = None):
    """Model class index -> dataset class index (-1 where there is no counterpart), plus a last
    entry so that -1 maps to -1. Without ``mapping``, classes match by name."""
    import numpy as np

    lut = np.full(len(model_classes) + 1, -1, np.int64)
    for i, name in enumerate(model_classes):
        dest = mapping.get(name) if mapping is not None else name
        if dest in target:
            lut[i] = target.index(dest)
    return lut


def evaluate_model(model, spec: str, split: str = "all", synthetic_seed: int = 9000, rooms: list[str] | None = None,
                   mapping: dict | None = None, progress=None, options=None, workers=None,
                   drop_colour: bool = False) -> dict:
    """Segment every scan of a dataset with ``model`` and score it (the evaluate output, plus
    ``model`` and ``data`` entries). ``split``: all scans, or the train/val side of the default
    room split (``data.val_fraction`` 0.15, seed 0, as ``icm3d train`` makes it without --val).
    The dataset's stuff classes (wall, floor, ...) are excluded from the instance metrics.
    ``options``: the :class:`~icm3d_cli.pipeline.segment.SegmentOptions` to segment with (default:
    the model's own settings); ``workers``: :class:`~.block_workers.BlockWorkers` sharing each
    scan's blocks (same result); ``drop_colour``: segment each scan as if it had no colours (how
    much a model leans on them)."""
    from icm3d_cli.config import DataConfig, RunConfig
    from icm3d_cli.data.datasets import open_dataset, split_by_room
    from icm3d_cli.metrics import EvalScan, evaluate
    from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan

    if split not in ("all", "train", "val"):
        raise UsageError(f"--split must be all, train or val, got {split!r}")
    data = open_dataset(spec, seed=synthetic_seed)
    if split != "all":
        train, val = split_by_room(data, DataConfig().val_fraction, RunConfig().seed)
        data = val if split == "val" else train
    missing = [r for r in rooms or () if not data.scenes_in([r])]
    if missing:
        known = sorted({s.room for s in data.scenes})
        shown = ", ".join(known[:8]) + (", ..." if len(known) > 8 else "")
        raise UsageError(f"--rooms {', '.join(missing)}: no room of {spec} is named so or starts so (its rooms: {shown})")
    scenes = data.scenes_in(rooms or ())
    if not scenes:
        raise UsageError(f"--data {spec}: no scans to evaluate")
    target = list(data.class_names)
    lut = class_lut(model.class_names, target, mapping)
    evals, names = [], []
    for k, ref in enumerate(scenes):
        scan = ref.load()
        if drop_colour:
            scan = replace(scan, rgb=None, rgb_stored=None)
        seg, _ = segment_scan(scan, model, options or SegmentOptions(), workers=workers)
        evals.append(EvalScan(scan.instance, scan.semantic, seg.instance, lut[seg.semantic], seg.score, name=ref.name))
        names.append(ref.name)
        if progress:
            progress(k + 1, len(scenes), ref.name)
    exclude = [c for c in target if c in data.stuff]
    result = evaluate(evals, target, exclude)
    result["model"] = {"name": model.name, "sha256": model.sha256}
    result["data"] = {"spec": spec, "split": split, "synthetic_seed": synthetic_seed, "scans": names, "excluded": exclude,
                      "colours_dropped": drop_colour}
    return result
