"""The fused network against its textbook form, folding, bf16, batching, and gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from icm3d_cli.model.backbones import BACKBONES, gather_points, interpolate
from icm3d_cli.model.fold import fold_batchnorm, to_inference
from icm3d_cli.model.layers import GroupedLinearBN
from icm3d_cli.model.network import build_network, infer
from icm3d_cli.model.neighbours import compute_batch, compute_neighbourhoods
from icm3d_cli.model.reference import forward_naive

from .conftest import make_block, small_pointnet, small_pointnet2


def _warm_bn(net, feats, nb, steps=3):
    """Give BatchNorm non-trivial running statistics (and random affine parameters)."""
    torch.manual_seed(1)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            with torch.no_grad():
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    net.train()
    with torch.no_grad():
        for _ in range(steps):
            net(feats, nb)
    net.eval()


def _setup(config, n=1024, seed=0, batch=1):
    torch.manual_seed(seed)
    blocks = [make_block(n=n, seed=seed + b) for b in range(batch)]
    nb = compute_batch([b[0] for b in blocks], config)
    feats = torch.from_numpy(np.stack([b[1] for b in blocks]))
    net = build_network(config)
    _warm_bn(net, feats, nb)
    return net, feats, nb


CONFIGS = {
    "pointnet2-project": lambda: small_pointnet2(num_cubes=8),
    "pointnet2-flatten": lambda: small_pointnet2(num_cubes=8, paradigm="flatten"),
    "pointnet-project": lambda: small_pointnet(num_cubes=8),
    "pointnet2-nocoords": lambda: small_pointnet2(num_cubes=8, score_cube_coords=False),
    "pointnet2-centroid": lambda: small_pointnet2(num_cubes=8, project_head="centroid"),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_fused_forward_matches_textbook_forward(name):
    config = CONFIGS[name]()
    net, feats, nb = _setup(config, batch=2)
    with torch.no_grad():
        fast = net(feats, nb)
        slow = forward_naive(net, feats, nb)
    for field in ("score_logits", "sem_logits", "proj_logits", "flat_logits", "offset", "objectness"):
        a, b = getattr(fast, field), getattr(slow, field)
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    ns = config.num_cubes
    assert fast.score_logits.shape == (2, ns ** 3)
    assert fast.sem_logits.shape == (2, 1024, config.num_classes)
    if config.paradigm == "project":
        assert fast.proj_logits.shape == (2, 1024, 3, ns)
    else:
        assert fast.flat_logits.shape == (2, 1024, ns ** 3)


def test_backbones_are_chosen_by_name():
    assert set(BACKBONES) == {"pointnet2", "pointnet"}
    assert type(build_network(small_pointnet2()).backbone) is BACKBONES["pointnet2"]
    assert type(build_network(small_pointnet()).backbone) is BACKBONES["pointnet"]


def test_embedding_bag_pooling_equals_gather_mean():
    torch.manual_seed(0)
    values = torch.randn(2, 50, 7)
    idx = torch.randint(0, 50, (2, 30, 5))
    net = build_network(small_pointnet2(num_cubes=3))
    pooled = net.score.pool(values, idx)
    want = torch.stack([values[b][idx[b]].mean(1) for b in range(2)])
    torch.testing.assert_close(pooled, want)


def test_interpolate_and_gather_match_loops():
    torch.manual_seed(0)
    values = torch.randn(2, 20, 4)
    idx = torch.randint(0, 20, (2, 33, 3))
    w = torch.rand(2, 33, 3)
    want = torch.stack([(values[b][idx[b]] * w[b][..., None]).sum(1) for b in range(2)])
    torch.testing.assert_close(interpolate(values, idx, w), want)
    torch.testing.assert_close(gather_points(values, idx), torch.stack([values[b][idx[b]] for b in range(2)]))


def test_grouped_linear_is_block_diagonal_and_stays_so():
    layer = GroupedLinearBN(3, 4, 5, bn=False, relu=False)
    x = torch.randn(6, 12, requires_grad=True)
    layer(x).sum().backward()
    grad = layer.linear.weight.grad
    mask = layer.mask.bool()
    assert (grad[~mask] == 0).all() and (grad[mask] != 0).any()
    # branch 1's outputs do not depend on branch 0's inputs
    x2 = x.detach().clone()
    x2[:, :4] += 100.0
    torch.testing.assert_close(layer(x2)[:, 5:], layer(x.detach())[:, 5:])


@pytest.mark.parametrize("name", ["pointnet2-project", "pointnet2-flatten", "pointnet-project", "pointnet2-centroid"])
def test_folded_batchnorm_matches_unfolded(name):
    net, feats, nb = _setup(CONFIGS[name]())
    folded = fold_batchnorm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in net.modules())  # original untouched
    a, b = infer(net, feats, nb), infer(folded, feats, nb)
    for field in ("cube_score", "sem_prob", "proj", "flat"):
        if getattr(a, field) is not None:
            torch.testing.assert_close(getattr(a, field), getattr(b, field), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["pointnet2-project", "pointnet2-centroid"])
def test_bf16_paths_are_close_to_fp32(name):
    net, feats, nb = _setup(CONFIGS[name]())
    ref = infer(net, feats, nb)
    auto = infer(net, feats, nb, precision="bf16")
    pure = infer(to_inference(net, dtype=torch.bfloat16), feats, nb)
    # bf16 keeps about 3 significant digits: errors measured 1e-4..3e-4, except the centroid head's
    # maps in pure bf16 (boxes drawn from bf16 offsets, a min of ramps: 1.6e-2). An untrained
    # network's outputs span little (cube scores 0.0083-0.0088), so the pattern across points is
    # checked too: a constant or unrelated output would fail the correlation.
    proj_tol = 2e-3 if name == "pointnet2-project" else 3e-2
    for pred, tol in ((auto, min(proj_tol, 3e-3)), (pure, proj_tol)):
        assert pred.proj.dtype == torch.float32
        assert 0 < (pred.proj - ref.proj).abs().max() < tol  # > 0: the bf16 path did run
        assert (pred.cube_score - ref.cube_score).abs().max() < 1e-3
        assert (pred.sem_prob - ref.sem_prob).abs().max() < 2e-3
        # cube scores span about 5e-4 here, a few bf16 steps: their pattern survives less exactly
        for key, least in (("proj", 0.95), ("cube_score", 0.6), ("sem_prob", 0.95)):
            a, b = getattr(pred, key).flatten().double(), getattr(ref, key).flatten().double()
            assert torch.corrcoef(torch.stack([a, b]))[0, 1] > least, key


def test_batch_equals_single_blocks():
    config = CONFIGS["pointnet2-project"]()
    net, feats, nb = _setup(config, batch=2)
    both = infer(net, feats, nb)
    for b in range(2):
        one = infer(net, feats[b : b + 1], nb.select(b))
        torch.testing.assert_close(one.proj[0], both.proj[b], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(one.cube_score[0], both.cube_score[b], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["pointnet2-project", "pointnet2-centroid", "pointnet2-flatten", "pointnet-project"])
def test_without_a_cube_table_the_score_head_is_skipped_and_nothing_else_changes(name):
    config = CONFIGS[name]()
    net, feats, nb = _setup(config, batch=2)
    lean_nb = compute_batch([nb.xyz[b].numpy() for b in range(2)], config, cubes=False)
    full, lean = infer(net, feats, nb), infer(net, feats, lean_nb)
    assert full.cube_score is not None and lean.cube_score is None
    for key in ("proj", "flat", "sem_prob"):
        if getattr(full, key) is not None:
            torch.testing.assert_close(getattr(lean, key), getattr(full, key), rtol=0, atol=0)


def test_every_parameter_gets_a_gradient():
    config = CONFIGS["pointnet2-project"]()
    net, feats, nb = _setup(config)
    net.train()
    out = net(feats, nb)
    loss = out.proj_logits.sigmoid().mean() + out.score_logits.mean() + F.log_softmax(out.sem_logits, -1).mean()
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing
    assert all(p.grad.abs().sum() > 0 for n, p in net.named_parameters() if "weight" in n and "bn" not in n)


def test_full_size_default_network_runs():
    from icm3d_cli.model.config import ModelConfig

    config = ModelConfig()
    xyz, feats, *_ = make_block(n=4096, seed=5)
    nb = compute_neighbourhoods(xyz, config)
    pred = infer(build_network(config).eval(), torch.from_numpy(feats)[None], nb)
    assert pred.proj.shape == (1, 4096, 3, 20) and pred.cube_score.shape == (1, 8000)
    assert pred.sem_prob.shape == (1, 4096, 13)


def test_network_exports_with_flat_tensor_inputs():
    """Forward is plain tensor math: ``torch.export`` captures it and the graph replays on another
    block (the export issue's starting point)."""
    from icm3d_cli.model.neighbours import Neighbourhoods

    config = CONFIGS["pointnet2-project"]()
    net, feats, nb = _setup(config)
    folded = fold_batchnorm(net)

    class Flat(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, features, *tensors):
            out = self.inner(features, Neighbourhoods.from_tensors(4, tensors))
            return out.proj_logits, out.score_logits, out.sem_logits

    wrapper = Flat(folded)
    with torch.no_grad():
        traced = torch.export.export(wrapper, (feats, *nb.tensors()), strict=False).module()
        xyz2, feats2, *_ = make_block(n=1024, seed=11)
        nb2 = compute_neighbourhoods(xyz2, config)
        f2 = torch.from_numpy(feats2)[None]
        for a, b in zip(traced(f2, *nb2.tensors()), wrapper(f2, *nb2.tensors())):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_tiny_block_with_fewer_points_than_samples_runs():
    from icm3d_cli.model.config import ModelConfig

    config = ModelConfig(num_cubes=5)
    xyz, feats, *_ = make_block(n=100, seed=2)
    nb = compute_neighbourhoods(xyz, config)
    assert nb.level_xyz[0].shape == (1, 1024, 3) and nb.cube_idx.shape == (1, 125, 32)
    pred = infer(build_network(config).eval(), torch.from_numpy(feats)[None], nb)
    assert torch.isfinite(pred.proj).all() and pred.proj.shape == (1, 100, 3, 5)


def test_mean_pool_gradient_matches_embedding_bag_and_is_exact():
    """The cube pool's training path (``heads.MeanPool``) against torch's ``embedding_bag``:
    same values, same gradients (rows no cube uses get zero), and a numerical gradient check."""
    from icm3d_cli.model.heads import MeanPool

    torch.manual_seed(0)
    values = torch.randn(40, 6, requires_grad=True)
    idx = torch.randint(0, 30, (25, 7))  # rows 30..39 unused
    grad = torch.randn(25, 6)
    out = MeanPool.apply(values, idx)
    (mine,) = torch.autograd.grad(out, values, grad)
    ref_values = values.detach().clone().requires_grad_()
    ref = F.embedding_bag(idx, ref_values, mode="mean")
    (want,) = torch.autograd.grad(ref, ref_values, grad)
    torch.testing.assert_close(out, ref)
    torch.testing.assert_close(mine, want)
    assert (mine[30:] == 0).all()
    double = values.detach().double().requires_grad_()
    assert torch.autograd.gradcheck(lambda v: MeanPool.apply(v, idx), (double,))
    net = build_network(small_pointnet2(num_cubes=3))
    batched = torch.randn(2, 50, 4, requires_grad=True)
    cube_idx = torch.randint(0, 50, (2, 27, 5))
    with torch.no_grad():
        plain = net.score.pool(batched, cube_idx)
    torch.testing.assert_close(net.score.pool(batched, cube_idx), plain)  # the training path, batched
