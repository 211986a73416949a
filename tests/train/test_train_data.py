"""Training samples: one dataset or two mixed, reproducible from (seed, i)."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.config import resolve_config
from icm3d_cli.data.classes import INDOOR_CLASSES, SCANNET20_CLASSES
from icm3d_cli.data.datasets import open_dataset
from icm3d_cli.pipeline.train_data import BlockDataset, mixed_in_scan
from icm3d_cli.scan import Scan
from tests.train.test_train import TINY


def test_a_mixed_in_scan_loses_its_stuff_instances_then_takes_the_training_classes():
    names = list(INDOOR_CLASSES)
    labels = ["wall", "ceiling", "desk", "lamp", "chair"]
    scan = Scan(xyz=np.zeros((5, 3), np.float32), semantic=np.array([names.index(n) for n in labels], np.int32),
                instance=np.array([1, 2, 3, 4, 5], np.int32), class_names=names)
    out = mixed_in_scan(scan, frozenset({"wall", "floor", "ceiling"}), False, SCANNET20_CLASSES)
    assert out.class_names == list(SCANNET20_CLASSES)
    np.testing.assert_array_equal(out.semantic, [0, -1, SCANNET20_CLASSES.index("desk"), -1, SCANNET20_CLASSES.index("chair")])
    # wall and ceiling are background; the lamp, a class ScanNet lacks, stays an instance
    assert out.instance[0] == 0 and out.instance[1] == 0 and len(set(out.instance[2:].tolist())) == 3 and out.instance[2:].min() > 0
    kept = mixed_in_scan(scan, frozenset({"wall", "floor", "ceiling"}), True, SCANNET20_CLASSES)
    np.testing.assert_array_equal(kept.instance, scan.instance)


def test_without_a_mix_in_the_scans_drawn_are_the_plain_ones():
    config = resolve_config(TINY, [])
    data = open_dataset(config.data.train)
    dataset = BlockDataset(data, config, 20)
    for i in range(20):
        rng, plain = np.random.default_rng([0, i]), np.random.default_rng([0, i])
        assert dataset.source_of(rng) == (False, int(plain.integers(len(data))))
        assert rng.random() == plain.random()  # nothing more was drawn


@pytest.mark.parametrize("share", [0.25, 0.75])
def test_a_mix_in_gives_its_share_of_the_blocks_with_the_training_classes(share):
    config = resolve_config(TINY, ["data.mix=\"synthetic:tabletop:2\"", f"data.mix_share={share}"]).with_data_classes(INDOOR_CLASSES)
    data, mix = open_dataset(config.data.train), open_dataset(config.data.mix)
    dataset = BlockDataset(data, config, 400, mix=mix)
    sources = [dataset.source_of(np.random.default_rng([0, i])) for i in range(400)]
    mixed = [k for m, k in sources if m]
    assert abs(len(mixed) / 400 - share) < 0.08
    assert set(mixed) == {0, 1} and {k for m, k in sources if not m} == {0, 1, 2}
    # a tabletop block, its classes on the indoor list: floor, table and box kept, the rest -1
    i = next(i for i, (m, _) in enumerate(sources) if m)
    sample = dataset[i]
    semantic = sample.targets.semantic.numpy()
    allowed = {INDOOR_CLASSES.index(c) for c in ("floor", "table", "box")} | {-1}
    assert set(np.unique(semantic).tolist()) <= allowed and (semantic >= 0).any()
    again = dataset[i]
    np.testing.assert_array_equal(sample.features.numpy(), again.features.numpy())


def test_check_metres_refuses_millimetres_not_a_large_site_or_a_stray_point():
    from icm3d_cli.errors import InputError
    from icm3d_cli.pipeline.train_data import check_metres
    from icm3d_cli.scan import Scan

    rng = np.random.default_rng(0)
    room = rng.random((5000, 3)) * [8.0, 6.0, 3.0]
    stray = room.copy()
    stray[0] = [5000.0, 0.0, 0.0]  # one reflection far out
    for fine in (room, stray, room * [40.0, 40.0, 1.0]):  # a room, the same with a stray point, a 320 m site
        assert check_metres(Scan(xyz=fine.astype(np.float32)), "s").num_points == 5000
    with pytest.raises(InputError, match="too large for metres"):
        check_metres(Scan(xyz=(room * 1000.0).astype(np.float32)), "mm")
