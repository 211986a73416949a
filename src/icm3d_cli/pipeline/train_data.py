"""Training blocks: sample ``i`` of a run is a pure function of ``(seed, i)``.

That makes training deterministic per seed whatever the number of DataLoader workers, lets a
resumed run draw exactly the blocks the uninterrupted run would have, and lets DDP ranks split a
global batch without coordination. Scans are read lazily and cached per worker process.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch

from icm3d_cli.config import TrainConfig
from icm3d_cli.data.blocks import BlockSampler
from icm3d_cli.data.datasets import Dataset
from icm3d_cli.model.neighbours import Neighbourhoods, compute_neighbourhoods, stack_neighbourhoods
from icm3d_cli.model.targets import BlockTargets, build_targets
from icm3d_cli.scan import Scan


def training_scan(scan: Scan, stuff: frozenset[str], stuff_as_instances: bool) -> Scan:
    """A dataset scan as training sees it: stuff classes (wall, floor, ...) keep their semantic
    label but are no instance unless ``stuff_as_instances``."""
    from icm3d_cli.data.synthetic import stuff_to_background

    if stuff_as_instances or not stuff or scan.class_names is None:
        return scan
    return stuff_to_background(scan, stuff)


@dataclass
class TrainSample:
    features: torch.Tensor  # (N, C) float32
    neighbourhoods: Neighbourhoods  # batch of one
    targets: BlockTargets


class BlockDataset(torch.utils.data.Dataset):
    """``dataset[i]``: training sample ``i`` (random scan, random augmented block, targets and
    neighbourhoods), reproducible from ``(seed, i)``."""

    def __init__(self, data: Dataset, config: TrainConfig, length: int) -> None:
        if len(data) == 0:
            raise ValueError("the training dataset has no scans")
        self.data, self.config, self.length = data, config, length
        self._samplers: OrderedDict[int, BlockSampler] = OrderedDict()

    def __len__(self) -> int:
        return self.length

    def _sampler(self, k: int) -> BlockSampler:
        if k in self._samplers:
            self._samplers.move_to_end(k)
            return self._samplers[k]
        scan = training_scan(self.data.scenes[k].load(), self.data.stuff, self.config.data.stuff_as_instances)
        sampler = BlockSampler(scan, self.config.blocks, self.config.augment)
        self._samplers[k] = sampler
        while len(self._samplers) > max(self.config.data.cache_scans, 1):
            self._samplers.popitem(last=False)
        return sampler

    def __getitem__(self, i: int) -> TrainSample:
        rng = np.random.default_rng([self.config.run.seed, int(i)])
        block = self._sampler(int(rng.integers(len(self.data))))
        block = block.sample(rng)
        model = self.config.model
        semantic = block.semantic if block.semantic is not None else np.full(len(block.xyz), -1, np.int32)
        instance = block.instance if block.instance is not None else np.zeros(len(block.xyz), np.int32)
        targets = build_targets(block.xyz, instance, semantic, model, with_flatten=False)
        nb = compute_neighbourhoods(block.xyz, model)
        return TrainSample(torch.from_numpy(np.ascontiguousarray(block.features, np.float32)), nb, targets)


def collate(samples: list[TrainSample]) -> tuple[torch.Tensor, Neighbourhoods, list[BlockTargets]]:
    return (torch.stack([s.features for s in samples]), stack_neighbourhoods([s.neighbourhoods for s in samples]),
            [s.targets for s in samples])
