"""Training blocks: sample ``i`` of a run is a pure function of ``(seed, i)``.

That makes training deterministic per seed whatever the number of DataLoader workers, lets a
resumed run draw exactly the blocks the uninterrupted run would have, and lets DDP ranks split a
global batch without coordination. Scans are read lazily and cached per worker process.

With a mix-in dataset (``data.mix``) sample ``i`` first draws which dataset it comes from
(``data.mix_share`` of the blocks from the mix-in), then the scan; a mix-in scan's classes are
moved onto the training dataset's list, so one model learns from both.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch

from icm3d_cli.config import TrainConfig
from icm3d_cli.data.blocks import BlockSampler
from icm3d_cli.data.datasets import Dataset
from icm3d_cli.errors import Icm3dError, InputError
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


def mixed_in_scan(scan: Scan, stuff: frozenset[str], stuff_as_instances: bool, class_names: tuple[str, ...]) -> Scan:
    """A mix-in dataset's scan as training sees it: its own stuff made background first (as
    :func:`training_scan`), then its classes moved onto ``class_names`` (a class the list lacks
    becomes -1 and keeps its instance, as ScanNet's other-class objects do)."""
    from icm3d_cli.data.classes import class_mapping, remap_classes

    scan = training_scan(scan, stuff, stuff_as_instances)
    if scan.class_names is None or scan.semantic is None:
        return scan
    return remap_classes(scan, class_mapping(scan.class_names, class_names), class_names)


TRAIN_UNIT_EXTENT = 2000.0  # units: a training scan wider than this (robustly) is refused as a units mistake


def check_metres(scan: Scan, name: str) -> Scan:
    """``scan``, refused when even without its 0.1 % most outlying points it spans more than
    2,000 units (a millimetre room is 5,000 or more; a metres scan of that size is no room or
    tabletop, and would train on blocks of a few points, silently). Training has no ``--scale``,
    so the fix is to rescale the file, or to cut a large site into smaller files."""
    xyz = scan.xyz[np.isfinite(scan.xyz).all(axis=1)]
    if len(xyz) < 2:
        return scan
    low, high = np.percentile(xyz.astype(np.float64), [0.1, 99.9], axis=0)
    extent = high - low
    if float(extent.max()) > TRAIN_UNIT_EXTENT:
        size = " x ".join(f"{e:,.0f}" for e in extent)
        raise InputError(f"the scan spans {size} units (its 0.1 % most outlying points aside), too large for "
                         f"metres (training reads metres): rescale the file, e.g. icm3d convert SCAN.ply SCAN_m.ply "
                         f"--scale 0.001 for millimetres, or cut a site this large into smaller files", scan.source or name)
    return scan


@dataclass(frozen=True)
class ScanFailure:
    """A scan that training could not use, handed on as data: an exception raised in a DataLoader
    worker reaches the main process wrapped in the worker's traceback, this keeps its one line."""

    error: Icm3dError


@dataclass
class TrainSample:
    features: torch.Tensor  # (N, C) float32
    neighbourhoods: Neighbourhoods  # batch of one
    targets: BlockTargets


class BlockDataset(torch.utils.data.Dataset):
    """``dataset[i]``: training sample ``i`` (random scan, random augmented block, targets and
    neighbourhoods), reproducible from ``(seed, i)``. ``mix``: the mix-in dataset, if any."""

    def __init__(self, data: Dataset, config: TrainConfig, length: int, mix: Dataset | None = None) -> None:
        if len(data) == 0:
            raise ValueError("the training dataset has no scans")
        if mix is not None and len(mix) == 0:
            raise ValueError("the mix-in dataset has no scans")
        self.data, self.config, self.length, self.mix = data, config, length, mix
        self._samplers: OrderedDict[tuple[bool, int], BlockSampler] = OrderedDict()

    def __len__(self) -> int:
        return self.length

    def _sampler(self, mixed: bool, k: int) -> BlockSampler:
        key = (mixed, k)
        if key in self._samplers:
            self._samplers.move_to_end(key)
            return self._samplers[key]
        keep_stuff = self.config.data.stuff_as_instances
        if mixed:
            assert self.mix is not None
            ref = self.mix.scenes[k]
            scan = mixed_in_scan(check_metres(ref.load(), ref.name), self.mix.stuff, keep_stuff, self.data.class_names)
        else:
            ref = self.data.scenes[k]
            scan = training_scan(check_metres(ref.load(), ref.name), self.data.stuff, keep_stuff)
        sampler = BlockSampler(scan, self.config.blocks, self.config.augment)
        self._samplers[key] = sampler
        while len(self._samplers) > max(self.config.data.cache_scans, 1):
            self._samplers.popitem(last=False)
        return sampler

    def source_of(self, rng: np.random.Generator) -> tuple[bool, int]:
        """(from the mix-in?, scan index) of the sample whose generator is ``rng``; without a
        mix-in it draws only the scan, so runs without one draw the blocks they always did."""
        mixed = self.mix is not None and bool(rng.random() < self.config.data.mix_share)
        source = self.mix if mixed else self.data
        assert source is not None
        return mixed, int(rng.integers(len(source)))

    def __getitem__(self, i: int) -> TrainSample | ScanFailure:
        rng = np.random.default_rng([self.config.run.seed, int(i)])
        try:
            block = self._sampler(*self.source_of(rng))
        except Icm3dError as e:
            return ScanFailure(e)
        block = block.sample(rng)
        model = self.config.model
        semantic = block.semantic if block.semantic is not None else np.full(len(block.xyz), -1, np.int32)
        instance = block.instance if block.instance is not None else np.zeros(len(block.xyz), np.int32)
        targets = build_targets(block.xyz, instance, semantic, model, with_flatten=False)
        nb = compute_neighbourhoods(block.xyz, model)
        return TrainSample(torch.from_numpy(np.ascontiguousarray(block.features, np.float32)), nb, targets)


def collate(samples: list[TrainSample | ScanFailure]) -> tuple[torch.Tensor, Neighbourhoods, list[BlockTargets]] | ScanFailure:
    """A batch; or the first failure among its samples (the training loop raises its error)."""
    failed = next((s for s in samples if isinstance(s, ScanFailure)), None)
    if failed is not None:
        return failed
    return (torch.stack([s.features for s in samples]), stack_neighbourhoods([s.neighbourhoods for s in samples]),
            [s.targets for s in samples])
