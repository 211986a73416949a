"""The network inputs of a tiling, batch by batch, optionally computed ahead in worker processes.

Neighbourhoods (farthest-point sampling, ball queries, the cube kNN) cost about as much CPU as the
network itself, so where a core is free, one worker process computing the next batches while the
main process runs the network and decodes can hide most of that cost. Off by default
(``segment --prefetch N``): on the 2-vCPU development machine the main process's network ran
1.5x slower beside the worker, which cancelled the gain (docs/BENCHMARKS.md). The worker is a
``torch.utils.data.DataLoader`` worker (order kept; tensors come back through shared memory);
its results are the same arrays the in-process path computes, so outputs do not change.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from icm3d_cli.data.blocks import Tiling
from icm3d_cli.model.config import ModelConfig
from icm3d_cli.model.neighbours import Neighbourhoods, compute_batch, compute_neighbourhoods, row_multiplicity

PREFETCH_BATCHES = 4  # batches each worker keeps ready


@dataclass
class InputBatch:
    """Samples ``span`` of the tiling: ``features (B, R, C)`` (their first ``R`` rows), their
    neighbourhoods and, for a padded sample on its distinct rows, ``weights (R,)``: how many
    padded rows each row stands for."""

    span: slice
    features: torch.Tensor
    neighbourhoods: Neighbourhoods
    weights: np.ndarray | None = None


class TilingInputs(torch.utils.data.Dataset):
    """``inputs[k]``: batch ``k`` of ``tiling``.

    With ``pad``, a batch is ``batch_size`` samples (the last one shorter) of the tiling's ``N``
    rows each. Without, a batch is one sample's distinct points (its ``num_valid`` first rows),
    with neighbourhoods that stand for the padded rows (``compute_neighbourhoods(rows=N)``): the
    same predictions on fewer rows, so sparse windows (a room thinned to 4 cm fills a third of
    its rows on average) cost the network and the decoder less. ``InputBatch.weights`` then holds
    each row's multiplicity for the decoder."""

    def __init__(self, tiling: Tiling, config: ModelConfig, batch_size: int, pad: bool = True) -> None:
        self.tiling, self.config, self.pad = tiling, config, pad
        self.batch_size = batch_size if pad else 1

    def __len__(self) -> int:
        return -(-len(self.tiling) // self.batch_size)

    def __getitem__(self, k: int) -> InputBatch:
        start = k * self.batch_size
        stop = min(start + self.batch_size, len(self.tiling))
        if self.pad:
            xyz, features = self.tiling.batch(start, stop)
            return InputBatch(slice(start, stop), torch.from_numpy(features), compute_batch(list(xyz), self.config))
        rows, distinct = self.tiling.config.num_points, int(self.tiling.num_valid[start])
        xyz, features = self.tiling.batch(start, stop, distinct)
        nb = compute_neighbourhoods(xyz[0], self.config, rows)
        weights = row_multiplicity(distinct, rows) if distinct < rows else None
        return InputBatch(slice(start, stop), torch.from_numpy(features), nb, weights)


def _as_is(item: InputBatch) -> InputBatch:
    return item


def _single_thread(_: int) -> None:
    torch.set_num_threads(1)


def input_batches(tiling: Tiling, config: ModelConfig, batch_size: int, workers: int = 0,
                  pad: bool = True) -> Iterator[InputBatch]:
    """Every batch of ``tiling`` in order (see :class:`TilingInputs` for ``pad``); ``workers > 0``
    computes them ahead in that many processes (not worth it, and not used, for fewer than 3
    batches)."""
    inputs = TilingInputs(tiling, config, batch_size, pad)
    if workers <= 0 or len(inputs) < 3:
        for k in range(len(inputs)):
            yield inputs[k]
        return
    loader = torch.utils.data.DataLoader(inputs, batch_size=None, shuffle=False, num_workers=workers,
                                         collate_fn=_as_is, prefetch_factor=PREFETCH_BATCHES,
                                         worker_init_fn=_single_thread)
    yield from loader
