"""One batch of a tiling through the network: its arrays, its network inputs, its decoded windows.

Split in three steps so that another process can do the costly two (:mod:`.block_workers`):

1. :func:`window_arrays` (cheap): the batch's block-local coordinates and features.
2. :func:`network_inputs`: neighbourhoods (FPS, ball queries, 3-NN, cube kNN) of those arrays
   (the cube kNN only when the decoder reads cube scores: not for ``candidates = "votes"``).
3. :func:`predict_windows`: the network and the decoder -> a :class:`WindowResult` per sample.

Padded or distinct rows: with ``pad``, a batch is ``batch_size`` samples (the last one shorter)
of the tiling's ``N`` rows each. Without, a batch is one sample's distinct points (its
``num_valid`` first rows), with neighbourhoods that stand for the padded rows
(``compute_neighbourhoods(rows=N)``): the same predictions on fewer rows, so sparse windows (a
room thinned to 4 cm fills a third of its rows on average) cost the network and the decoder
less. ``InputBatch.weights`` then holds each row's multiplicity for the decoder.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

    from icm3d_cli.data.blocks import Tiling
    from icm3d_cli.model.config import ModelConfig
    from icm3d_cli.model.decode import BlockInstance, DecodeSettings
    from icm3d_cli.model.neighbours import Neighbourhoods
    from icm3d_cli.pipeline.models import Model


@dataclass
class WindowArrays:
    """Samples ``start .. stop - 1`` of a tiling: ``xyz (B, R, 3)`` and ``features (B, R, C)``
    float32 (their first ``R`` rows); ``rows``: the padded row count ``N`` when the batch is one
    sample's ``R < N`` distinct points, else None."""

    start: int
    stop: int
    xyz: np.ndarray
    features: np.ndarray
    rows: int | None = None


@dataclass
class InputBatch:
    """:class:`WindowArrays` made network inputs: ``features`` as a tensor, their neighbourhoods
    and, for distinct rows, ``weights (R,)``: how many padded rows each row stands for."""

    start: int
    stop: int
    features: torch.Tensor
    neighbourhoods: Neighbourhoods
    weights: np.ndarray | None = None


@dataclass
class WindowResult:
    """The decoded instances of one sample (``points`` index its rows) and its class
    probabilities ``semantic (R, C)`` float32."""

    instances: list[BlockInstance]
    semantic: np.ndarray


def num_batches(tiling: Tiling, batch_size: int, pad: bool) -> int:
    size = batch_size if pad else 1
    return -(-len(tiling) // size)


def window_arrays(tiling: Tiling, k: int, batch_size: int, pad: bool) -> WindowArrays:
    """Batch ``k`` of ``tiling`` (see the module docstring for ``pad``)."""
    size = batch_size if pad else 1
    start = k * size
    stop = min(start + size, len(tiling))
    if pad:
        return WindowArrays(start, stop, *tiling.batch(start, stop))
    rows, distinct = tiling.config.num_points, int(tiling.num_valid[start])
    xyz, features = tiling.batch(start, stop, distinct)
    return WindowArrays(start, stop, xyz, features, rows if distinct < rows else None)


def network_inputs(arrays: WindowArrays, config: ModelConfig, cubes: bool = True) -> InputBatch:
    """The neighbourhoods of a batch (the costly part of its inputs); ``cubes=False`` leaves out
    the cube-centre kNN (and so the cube score head) for a decoder that does not read cube scores."""
    import torch

    from icm3d_cli.model.neighbours import compute_batch, compute_neighbourhoods, row_multiplicity

    features = torch.from_numpy(arrays.features)
    if arrays.rows is None:
        return InputBatch(arrays.start, arrays.stop, features, compute_batch(list(arrays.xyz), config, cubes))
    xyz = arrays.xyz[0]
    nb = compute_neighbourhoods(xyz, config, arrays.rows, cubes)
    return InputBatch(arrays.start, arrays.stop, features, nb, row_multiplicity(len(xyz), arrays.rows))


def predict_windows(model: Model, batch: InputBatch, settings: DecodeSettings,
                    timings: dict[str, float]) -> list[WindowResult]:
    """Network and decoder on one batch; adds the seconds of each to ``timings["network"]`` and
    ``timings["decode"]``."""
    from icm3d_cli.model.decode import decode_block
    from icm3d_cli.model.network import infer

    t0 = time.perf_counter()
    feats, nb = batch.features, batch.neighbourhoods
    if model.device.type != "cpu":
        feats, nb = feats.to(model.device), nb.to(model.device)
    pred = infer(model.network, feats, nb, model.precision)
    if model.device.type != "cpu":
        pred = pred.map(lambda t: t.float().cpu())
    t1 = time.perf_counter()
    sem = pred.sem_prob.float().numpy()
    results = [WindowResult(decode_block(pred.select(i), settings, model.config.num_cubes, batch.weights), sem[i])
               for i in range(batch.stop - batch.start)]
    timings["network"] = timings.get("network", 0.0) + t1 - t0
    timings["decode"] = timings.get("decode", 0.0) + time.perf_counter() - t1
    return results


def process_batch(model: Model, arrays: WindowArrays, settings: DecodeSettings,
              timings: dict[str, float]) -> list[WindowResult]:
    """All three steps of one batch (what a block worker does), timed into ``timings``. Decoding
    by votes reads no cube scores, so their neighbourhoods and head are not computed."""
    t0 = time.perf_counter()
    batch = network_inputs(arrays, model.config, cubes=settings.candidates == "score")
    timings["neighbourhoods"] = timings.get("neighbourhoods", 0.0) + time.perf_counter() - t0
    return predict_windows(model, batch, settings, timings)
