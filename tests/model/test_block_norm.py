"""Per-block normalisation (``model.norm = "block"``): the layer against a naive reference, and
the network built with it (textbook form, inference copies, independence of the batch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icm3d_cli.model.config import ConfigError, ModelConfig
from icm3d_cli.model.fold import to_inference
from icm3d_cli.model.layers import BlockNorm
from icm3d_cli.model.network import build_network, infer
from icm3d_cli.model.neighbours import compute_batch
from icm3d_cli.model.reference import forward_naive

from .conftest import make_block, small_pointnet, small_pointnet2


def block_norm_naive(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    """Block by block, channel by channel, in float64."""
    out = np.empty(x.shape, np.float64)
    for b in range(x.shape[0]):
        rows = x[b].reshape(-1, x.shape[-1]).astype(np.float64)
        for c in range(x.shape[-1]):
            v = rows[:, c]
            normed = (v - v.mean()) / np.sqrt(((v - v.mean()) ** 2).mean() + eps)
            out[b].reshape(-1, x.shape[-1])[:, c] = normed * weight[c] + bias[c]
    return out


def _layer(channels: int, seed: int = 0) -> BlockNorm:
    torch.manual_seed(seed)
    layer = BlockNorm(channels)
    with torch.no_grad():
        layer.weight.uniform_(0.5, 1.5)
        layer.bias.uniform_(-0.5, 0.5)
    return layer


@pytest.mark.parametrize("shape", [(3, 50, 6), (2, 7, 5, 4)])
def test_block_norm_matches_naive_reference_with_and_without_autograd(shape):
    layer = _layer(shape[-1])
    x = torch.randn(*shape) * 3 + 2
    want = block_norm_naive(x.numpy(), layer.weight.detach().numpy(), layer.bias.detach().numpy())
    with_grad = layer(x.clone().requires_grad_())
    with torch.no_grad():
        in_place = layer(x.clone())
    np.testing.assert_allclose(with_grad.detach().numpy(), want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(in_place.numpy(), want, rtol=1e-5, atol=1e-5)


def test_block_norm_traced_and_one_row_paths_match_the_reference():
    """Traced for export, and for blocks of one row, the layer takes plain reductions instead of
    BatchNorm's kernel: the same values."""
    layer = _layer(5)
    x = torch.randn(3, 9, 4, 5)
    with torch.no_grad():
        traced = torch.jit.trace(layer, (x,))
    want = block_norm_naive(x.numpy(), layer.weight.detach().numpy(), layer.bias.detach().numpy())
    np.testing.assert_allclose(traced(x).detach().numpy(), want, rtol=1e-5, atol=1e-5)
    one = torch.randn(2, 1, 5)
    np.testing.assert_allclose(layer(one).detach().numpy(), np.broadcast_to(layer.bias.detach().numpy(), (2, 1, 5)), atol=1e-4)


def test_block_norm_gradients_are_exact():
    layer = _layer(3).double()
    x = torch.randn(2, 6, 3, dtype=torch.float64, requires_grad=True)
    weight, bias = (p.detach().clone().requires_grad_() for p in (layer.weight, layer.bias))

    def apply(x, weight, bias):
        return torch.func.functional_call(layer, {"weight": weight, "bias": bias}, (x,))

    assert torch.autograd.gradcheck(apply, (x, weight, bias))


def test_block_norm_in_bf16_is_close_to_float32():
    layer = _layer(8)
    x = torch.randn(2, 100, 8) * 10 + 50  # a large mean: float32 statistics keep it exact enough
    with torch.no_grad():
        ref = layer(x.clone())
        low = layer.to(torch.bfloat16)(x.to(torch.bfloat16))
    assert low.dtype == torch.bfloat16
    assert (low.float() - ref).abs().max() < 0.1


def test_unknown_norm_is_a_config_error():
    with pytest.raises(ConfigError, match="norm"):
        ModelConfig(norm="layer")
    assert ModelConfig.from_dict({}).norm == "batch"  # folders written before the field: BatchNorm


def _setup(config, batch=2, n=1024):
    blocks = [make_block(n=n, seed=b) for b in range(batch)]
    nb = compute_batch([b[0] for b in blocks], config)
    feats = torch.from_numpy(np.stack([b[1] for b in blocks]))
    torch.manual_seed(3)
    net = build_network(config)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, BlockNorm):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return net, feats, nb


CONFIGS = {
    "pointnet2-project": lambda: small_pointnet2(num_cubes=8, norm="block"),
    "pointnet2-flatten": lambda: small_pointnet2(num_cubes=8, paradigm="flatten", norm="block"),
    "pointnet-project": lambda: small_pointnet(num_cubes=8, norm="block"),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_block_norm_network_matches_textbook_forward(name):
    net, feats, nb = _setup(CONFIGS[name]())
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in net.modules())
    assert sum(isinstance(m, BlockNorm) for m in net.modules()) > 5
    net.eval()
    with torch.no_grad():
        fast = net(feats, nb)
        slow = forward_naive(net, feats, nb)
    for field in ("score_logits", "sem_logits", "proj_logits", "flat_logits"):
        a, b = getattr(fast, field), getattr(slow, field)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_block_norm_network_is_the_same_in_training_and_inference_and_per_block():
    """What BatchNorm cannot give: a block's outputs depend on that block alone, whichever mode
    and whichever other blocks share its batch; the inference copy (nothing to fold) agrees."""
    config = CONFIGS["pointnet2-project"]()
    net, feats, nb = _setup(config)
    net.train()
    with torch.no_grad():
        train_out = net(feats, nb)
    both = infer(net.eval(), feats, nb)
    torch.testing.assert_close(torch.sigmoid(train_out.proj_logits), both.proj, rtol=1e-4, atol=1e-5)
    for b in range(2):
        one = infer(net, feats[b:b + 1], nb.select(b))
        torch.testing.assert_close(one.proj[0], both.proj[b], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(one.cube_score[0], both.cube_score[b], rtol=1e-4, atol=1e-5)
    inference = to_inference(net)
    assert sum(isinstance(m, BlockNorm) for m in inference.modules()) == sum(isinstance(m, BlockNorm) for m in net.modules())
    folded = infer(inference, feats, nb)
    torch.testing.assert_close(folded.proj, both.proj)
    torch.testing.assert_close(folded.sem_prob, both.sem_prob)
