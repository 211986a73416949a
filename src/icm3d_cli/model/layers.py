"""Channels-last building blocks: ``Linear -> BatchNorm -> ReLU`` on tensors of shape ``(..., C)``.

The fused network code often computes a layer's pre-activation itself (splitting the weight by
input blocks, see :mod:`.backbones`) and then calls :meth:`LinearBN.post`; keeping the weight, the
normalisation and the activation as separate steps is also what makes BatchNorm folding
(:mod:`.fold`) a local rewrite.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _bn_last(bn: nn.Module, x: torch.Tensor) -> torch.Tensor:
    if isinstance(bn, nn.Identity):
        return x
    shape = x.shape
    return bn(x.reshape(-1, shape[-1])).reshape(shape)


class LinearBN(nn.Module):
    """``relu(bn(x @ W^T + b))`` over the last axis; ``bn``/``relu`` optional."""

    def __init__(self, in_channels: int, out_channels: int, bn: bool = True, relu: bool = True) -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels)
        self.bn: nn.Module = nn.BatchNorm1d(out_channels) if bn else nn.Identity()
        self.relu = relu

    @property
    def weight(self) -> torch.Tensor:
        return self.linear.weight

    @property
    def bias(self) -> torch.Tensor:
        return self.linear.bias

    def post(self, x: torch.Tensor) -> torch.Tensor:
        """Normalisation and activation of an already computed pre-activation."""
        x = _bn_last(self.bn, x)
        if not self.relu:
            return x
        return F.relu(x, inplace=not x.requires_grad)  # in place when no autograd graph needs x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.post(F.linear(x, self.weight, self.bias))


class GroupedLinearBN(LinearBN):
    """``groups`` independent branches as one block-diagonal linear layer.

    Input and output channels are laid out branch after branch (``[x-branch | y-branch | z-branch]``).
    The weight is a full ``(G*out, G*in)`` matrix multiplied by a fixed block-diagonal mask, so one
    matmul serves all branches, gradients of the off-diagonal blocks are zero and BatchNorm folding
    works as for :class:`LinearBN`.
    """

    def __init__(self, groups: int, in_channels: int, out_channels: int, bn: bool = True, relu: bool = True) -> None:
        super().__init__(groups * in_channels, groups * out_channels, bn=bn, relu=relu)
        mask = torch.block_diag(*[torch.ones(out_channels, in_channels) for _ in range(groups)])
        self.register_buffer("mask", mask, persistent=False)
        with torch.no_grad():
            self.linear.weight.mul_(mask)
            # each branch sees in_channels inputs, not G*in: rescale the default init accordingly
            self.linear.weight.mul_(groups ** 0.5)

    @property
    def weight(self) -> torch.Tensor:
        return self.linear.weight * self.mask


def mlp(in_channels: int, widths: tuple[int, ...], bn: bool = True) -> nn.ModuleList:
    """Stack of :class:`LinearBN` layers with the given output widths."""
    layers = nn.ModuleList()
    for width in widths:
        layers.append(LinearBN(in_channels, width, bn=bn))
        in_channels = width
    return layers


def run(layers: nn.ModuleList, x: torch.Tensor, start: int = 0) -> torch.Tensor:
    for layer in list(layers)[start:]:
        x = layer(x)
    return x
