"""The public Python API of icm3d (the CLI is built on it).

>>> from icm3d_cli import api
>>> model = api.load_model("indoor-synthetic")          # a shipped name or a model folder
>>> seg = api.segment(xyz, rgb, model=model)            # xyz (N, 3) metres, rgb (N, 3) uint8
>>> seg.instance, seg.semantic, seg.score, seg.instances

``segment`` keeps the order of the points; points with non-finite coordinates get instance 0,
semantic -1, score 0. Options are those of :class:`~icm3d_cli.pipeline.segment.SegmentOptions`
(``score_threshold``, ``nms_iou``, ``min_points``, ``scan_min_points``, ``block_size``, ``stride``, ``voxel_size``,
``scale``...). A scan's blocks can be shared with helper processes:
``with api.BlockWorkers(model, 1) as helpers: api.segment(xyz, model=model, workers=helpers)``
gives the same result on two cores in less time (``segment_files`` takes ``workers=`` too; the
helpers are spawned, so a script starting them needs the ``if __name__ == "__main__":`` guard).
Errors are :class:`~icm3d_cli.errors.Icm3dError` subclasses
(``ModelError`` for a bad model folder, ``InputError`` for bad data, ``UsageError`` for bad options).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.pipeline.block_workers import BlockWorkers
from icm3d_cli.pipeline.models import DEFAULT_MODEL, Model, open_model, resolve_model
from icm3d_cli.pipeline.segment import SegmentOptions, scan_warnings, segment_scan
from icm3d_cli.pipeline.segment_batch import BatchOptions, BatchResult, Reporter, run_batch
from icm3d_cli.scan import Scan, Segmentation

__all__ = ["DEFAULT_MODEL", "BlockWorkers", "Model", "Scan", "Segmentation", "SegmentOptions", "load_model", "segment",
           "segment_scan_object", "segment_files", "export_clouds", "export_network"]

_CACHE: dict[tuple[str, str, str], Model] = {}
log = logging.getLogger("icm3d")


def load_model(name_or_path: str | os.PathLike[str] = DEFAULT_MODEL, device: str = "cpu",
               precision: str = "fp32") -> Model:
    """A model ready for inference: a shipped model name (``models/``, or a folder on
    ``$ICM3D_MODELS``) or the path of a model folder. ``device``: ``cpu``, ``cuda[:N]`` or
    ``auto``; ``precision``: ``fp32`` or ``bf16``."""
    return open_model(name_or_path, device, precision)


def _paths(inputs: Sequence[str | os.PathLike[str]] | str | os.PathLike[str]) -> list[str | os.PathLike[str]]:
    """One input (a file, folder or glob) as a list of one: a string is no list of names."""
    return [inputs] if isinstance(inputs, (str, os.PathLike)) else list(inputs)


def _model(model: Model | str | os.PathLike[str]) -> Model:
    """``model`` itself, or the model of a name/path loaded once per process (CPU, fp32)."""
    if isinstance(model, Model):
        return model
    if not isinstance(model, (str, os.PathLike)):
        raise UsageError(f"model must be a Model (api.load_model), a shipped model name or a folder, got {type(model).__name__}")
    key = (str(resolve_model(model).resolve()), "cpu", "fp32")
    if key not in _CACHE:
        _CACHE[key] = open_model(key[0])
    return _CACHE[key]


def segment(xyz: np.ndarray, rgb: np.ndarray | None = None, model: Model | str | os.PathLike[str] = DEFAULT_MODEL,
            workers: BlockWorkers | None = None, **options: Any) -> Segmentation:
    """Instances and classes of every point of ``xyz (N, 3)`` (metres; float32 or float64) with
    optional ``rgb (N, 3)`` (uint8, or floats in 0-1), the blocks shared with ``workers`` if given.
    ``options``: see :class:`SegmentOptions`."""
    from icm3d_cli.io.fields import to_uint8_colours

    xyz = np.asarray(xyz)
    if np.iscomplexobj(xyz):
        raise InputError(f"xyz must hold real numbers, got dtype {xyz.dtype}")
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) == 0:
        raise InputError(f"xyz must be a non-empty numeric (N, 3) array, got shape {xyz.shape}")
    if not np.issubdtype(xyz.dtype, np.number) or np.issubdtype(xyz.dtype, np.bool_):
        raise InputError(f"xyz must be a numeric (N, 3) array, got dtype {xyz.dtype}")
    if not np.issubdtype(xyz.dtype, np.floating):
        xyz = xyz.astype(np.float64)
    colours = None
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != xyz.shape:
            raise InputError(f"rgb must be (N, 3) like xyz {xyz.shape}, got {rgb.shape}")
        if not (np.issubdtype(rgb.dtype, np.integer) or np.issubdtype(rgb.dtype, np.floating)):
            raise InputError(f"rgb must hold numbers (uint8, 16-bit or 0-1 floats), got dtype {rgb.dtype}")
        colours = to_uint8_colours(rgb)
    return segment_scan_object(Scan(xyz=xyz, rgb=colours), model, workers, **options)


def segment_scan_object(scan: Scan, model: Model | str | os.PathLike[str] = DEFAULT_MODEL,
                        workers: BlockWorkers | None = None, **options: Any) -> Segmentation:
    """:func:`segment` for a :class:`Scan` (what ``icm3d_cli.io.read_scan`` returns). Logs (the
    ``icm3d`` logger) the warnings ``icm3d segment`` prints: units that do not look like metres,
    a model for another scale of scene, coordinates stored too coarsely."""
    settings = SegmentOptions.from_options(**options)  # before the model loads: a typo fails at once
    if workers is not None and not isinstance(workers, BlockWorkers):
        raise UsageError(f"workers must be an api.BlockWorkers (with api.BlockWorkers(model, 1) as helpers: ...), "
                         f"got {type(workers).__name__}")
    loaded = _model(model)
    for message in scan_warnings(scan.xyz, loaded, settings, scan.organised, scan.units, scan.rgb is not None):
        log.warning("%s: %s", scan.source or "scan", message)
    segmentation, _ = segment_scan(scan, loaded, settings, workers=workers)
    return segmentation


def segment_files(inputs: Sequence[str | Path] | str | Path, model: Model | str | os.PathLike[str] = DEFAULT_MODEL,
                  options: SegmentOptions | None = None, batch: BatchOptions | None = None,
                  reporter: Reporter | None = None, workers: BlockWorkers | None = None) -> BatchResult:
    """What ``icm3d segment`` does: every input file, folder or glob to ``X.icm3d.ply`` +
    ``X.icm3d.json`` (+ ``.png``), a failed file recorded and skipped; see
    :mod:`icm3d_cli.pipeline.segment_batch`."""
    return run_batch(_paths(inputs), _model(model), options or SegmentOptions(), batch or BatchOptions(), reporter, workers)


def export_clouds(inputs: Sequence[str | Path] | str | Path, to: str, out_dir: str | Path | None = None,
                  **kwargs: Any) -> list[Path]:
    """Labelled clouds to another tool's format; see :mod:`icm3d_cli.export.clouds`."""
    from icm3d_cli.export.clouds import export_files

    return export_files(_paths(inputs), to, None if out_dir is None else Path(out_dir), **kwargs)


def export_network(model: Model | str | os.PathLike[str], to: str, path: str | Path, **kwargs: Any) -> dict[str, Any]:
    """The network of ``model`` to ONNX or TorchScript, checked against the eager model; see
    :mod:`icm3d_cli.export.network`."""
    from icm3d_cli.export.network import export_network as run

    return run(_model(model), to, Path(path), **kwargs)
