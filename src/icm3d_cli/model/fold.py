"""Inference copies of a network: BatchNorm folded into the preceding linear layer.

In eval mode ``bn(W x + b) = s * (W x + b - mean) + beta`` with ``s = gamma / sqrt(var + eps)``,
i.e. a linear layer with weight ``s[:, None] * W`` and bias ``s * (b - mean) + beta``. Folding
removes one full pass over every activation tensor. Because the fused forward code splits weights
by *input* columns and folding scales *output* rows, the rewrite stays exact there too; the
block-diagonal mask of :class:`~.layers.GroupedLinearBN` is kept (the scaled zeros stay zero).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from .layers import LinearBN


@torch.no_grad()
def fold_layer(layer: LinearBN) -> None:
    """Fold ``layer.bn`` (running statistics) into ``layer.linear`` in place."""
    bn = layer.bn
    if not isinstance(bn, nn.BatchNorm1d):
        return
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    layer.linear.weight.mul_(scale[:, None])
    layer.linear.bias.copy_((layer.linear.bias - bn.running_mean) * scale + bn.bias)
    layer.bn = nn.Identity()


def fold_batchnorm(network: nn.Module, inplace: bool = False) -> nn.Module:
    """An eval-mode copy of ``network`` (or ``network`` itself) with every BatchNorm folded."""
    net = network if inplace else copy.deepcopy(network)
    net.eval()
    for module in net.modules():
        if isinstance(module, LinearBN):
            fold_layer(module)
    return net


def to_inference(network: nn.Module, fold: bool = True, dtype: torch.dtype = torch.float32) -> nn.Module:
    """Eval copy for inference: BatchNorm folded (default) and parameters cast to ``dtype``
    (``torch.bfloat16`` gives the pure-bf16 path; the inputs are cast by :func:`.network.infer`)."""
    net = fold_batchnorm(network) if fold else copy.deepcopy(network).eval()
    return net.to(dtype)
