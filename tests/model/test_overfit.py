"""Training end to end on one block: the loss falls and the decoded instances are the block's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icm3d_cli.model.decode import DecodeSettings, decode_block
from icm3d_cli.model.losses import LossWeights
from icm3d_cli.model.network import build_network, infer
from icm3d_cli.model.neighbours import compute_neighbourhoods
from icm3d_cli.model.targets import build_targets

from .conftest import fit_block, make_block, small_pointnet, small_pointnet2


@pytest.mark.slow
@pytest.mark.parametrize("backbone, paradigm, candidates, head", [
    ("pointnet2", "project", "score", "mlp"),
    # The flatten/PointNet score head does not reliably localise cubes within a few hundred steps
    # (it depends on the thread count's rounding); its category masks do, read through votes.
    ("pointnet", "flatten", "votes", "mlp"),
    ("pointnet2", "project", "score", "centroid"),  # the centroid project head (not the paper's)
])
def test_overfit_one_block(backbone, paradigm, candidates, head):
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the trajectory depends on the thread count; other tests change it
    try:
        _overfit(backbone, paradigm, candidates, head)
    finally:
        torch.set_num_threads(threads)


def _overfit(backbone: str, paradigm: str, candidates: str, head: str) -> None:
    make = small_pointnet2 if backbone == "pointnet2" else small_pointnet
    config = make(points=1024, num_cubes=10, paradigm=paradigm, project_head=head).replace(candidates=candidates)
    xyz, feats, instance, semantic = make_block(n=1024, num_instances=4, seed=0)
    nb = compute_neighbourhoods(xyz, config)
    targets = build_targets(xyz, instance, semantic, config)
    features = torch.from_numpy(feats)[None]
    net = build_network(config)
    weights = LossWeights(score_pos_weight=20.0)  # few positive cubes among Ns^3: speeds this test up
    losses = fit_block(net, features, nb, targets, weights, 400)
    assert np.mean(losses[-10:]) < 0.1 * np.mean(losses[:10])
    pred = infer(net.eval(), features, nb).select(0)
    found = decode_block(pred, DecodeSettings.from_config(config))
    for k in targets.instance_ids:
        gt = set(np.flatnonzero(instance == k).tolist())
        ious = [len(gt & set(i.points.tolist())) / len(gt | set(i.points.tolist())) for i in found]
        assert ious and max(ious) >= 0.5, f"instance {k} not found (IoUs {ious})"
        best = found[int(np.argmax(ious))]
        assert best.class_id == semantic[instance == k][0]
