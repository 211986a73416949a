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

import torch

from icm3d_cli.data.blocks import Tiling
from icm3d_cli.model.config import ModelConfig
from icm3d_cli.model.neighbours import Neighbourhoods, compute_batch

PREFETCH_BATCHES = 4  # batches each worker keeps ready


@dataclass
class InputBatch:
    """Samples ``span`` of the tiling: ``features (B, N, C)`` and their neighbourhoods."""

    span: slice
    features: torch.Tensor
    neighbourhoods: Neighbourhoods


class TilingInputs(torch.utils.data.Dataset):
    """``inputs[k]``: batch ``k`` (``batch_size`` samples, the last one shorter) of ``tiling``."""

    def __init__(self, tiling: Tiling, config: ModelConfig, batch_size: int) -> None:
        self.tiling, self.config, self.batch_size = tiling, config, batch_size

    def __len__(self) -> int:
        return -(-len(self.tiling) // self.batch_size)

    def __getitem__(self, k: int) -> InputBatch:
        start = k * self.batch_size
        stop = min(start + self.batch_size, len(self.tiling))
        xyz, features = self.tiling.batch(start, stop)
        nb = compute_batch(list(xyz), self.config)
        return InputBatch(slice(start, stop), torch.from_numpy(features), nb)


def _as_is(item: InputBatch) -> InputBatch:
    return item


def _single_thread(_: int) -> None:
    torch.set_num_threads(1)


def input_batches(tiling: Tiling, config: ModelConfig, batch_size: int, workers: int = 0) -> Iterator[InputBatch]:
    """Every batch of ``tiling`` in order; ``workers > 0`` computes them ahead in that many
    processes (not worth it, and not used, for fewer than 3 batches)."""
    inputs = TilingInputs(tiling, config, batch_size)
    if workers <= 0 or len(inputs) < 3:
        for k in range(len(inputs)):
            yield inputs[k]
        return
    loader = torch.utils.data.DataLoader(inputs, batch_size=None, shuffle=False, num_workers=workers,
                                         collate_fn=_as_is, prefetch_factor=PREFETCH_BATCHES,
                                         worker_init_fn=_single_thread)
    yield from loader
