"""Channels-last building blocks: ``Linear -> norm -> ReLU`` on tensors of shape ``(B, ..., C)``.

Two normalisations (``ModelConfig.norm``):

- ``"batch"``: BatchNorm over every row of the batch; inference uses its running statistics,
  folded into the linear layer (:mod:`.fold`).
- ``"block"``: :class:`BlockNorm`, each block (axis 0) normalised by its own per-channel mean and
  variance over all its rows (points, and neighbours in grouped ``(B, S, K, C)`` tensors), with a
  learnt affine map, in training and inference alike. What a block's prediction depends on is then
  that block alone, never the batch it was trained with nor statistics averaged over other scans.

The fused network code often computes a layer's pre-activation itself (splitting the weight by
input blocks, see :mod:`.backbones`) and then calls :meth:`LinearBN.post`; keeping the weight, the
normalisation and the activation as separate steps is also what makes BatchNorm folding
(:mod:`.fold`) a local rewrite.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import NORMS


class BlockNorm(nn.Module):
    """Per-block, per-channel normalisation of a channels-last ``(B, ..., C)`` tensor.

    ``y = (x - mean_b) / sqrt(var_b + eps) * weight + bias`` with ``mean_b``/``var_b`` (biased)
    over axes ``1 .. -2`` of block ``b``: instance normalisation, channels last. Statistics are
    taken in float32 for half-precision inputs. Parameter names match ``BatchNorm1d``'s
    affine ones, so weights copy across the two (:mod:`icm3d_cli.pipeline.init_weights`).
    """

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        stats = torch.float32 if x.dtype in (torch.float16, torch.bfloat16) else x.dtype
        c = x.shape[-1]
        if torch.jit.is_tracing() or x[0].numel() <= c:
            # exported graphs (ONNX has no training-mode BatchNorm to run) and one-row blocks
            # (which BatchNorm's kernel refuses): plain reductions
            dims = tuple(range(1, x.dim() - 1))
            var, mean = torch.var_mean(_cast(x, stats), dim=dims, keepdim=True, correction=0)
            scale = _cast(self.weight, stats) * torch.rsqrt(var + self.eps)
            shift = _cast(self.bias, stats) - mean * scale
            return torch.addcmul(_cast(shift, x.dtype), x, _cast(scale, x.dtype))
        # each block's rows as a batch of their own: BatchNorm's kernel with no running statistics
        # computes exactly these statistics, several times faster than var_mean over inner axes
        weight, bias = _cast(self.weight, stats), _cast(self.bias, stats)
        blocks = [F.batch_norm(_cast(x[b].reshape(-1, c), stats), None, None, weight, bias, True, 0.0, self.eps)
                  for b in range(x.shape[0])]
        out = blocks[0] if len(blocks) == 1 else torch.cat(blocks)
        return _cast(out, x.dtype).view(x.shape)

    def extra_repr(self) -> str:
        return f"{self.weight.shape[0]}, eps={self.eps}"


def _cast(t: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``t`` in ``dtype``, with no op at all when it already is (a traced no-op cast can break
    exported graphs: onnxruntime's optimiser then renames a subgraph's input)."""
    return t if t.dtype == dtype else t.to(dtype)


def make_norm(norm: str, channels: int) -> nn.Module:
    """The normalisation layer named by ``ModelConfig.norm``."""
    if norm == "batch":
        return nn.BatchNorm1d(channels)
    if norm == "block":
        return BlockNorm(channels)
    raise ValueError(f"norm must be one of {', '.join(NORMS)}, got {norm!r}")


def _bn_last(bn: nn.Module, x: torch.Tensor) -> torch.Tensor:
    if isinstance(bn, nn.Identity):
        return x
    if isinstance(bn, BlockNorm):
        return bn(x)
    shape = x.shape
    return bn(x.reshape(-1, shape[-1])).reshape(shape)


class LinearBN(nn.Module):
    """``relu(norm(x @ W^T + b))`` over the last axis; normalisation (``bn``, of kind ``norm``) and
    ``relu`` optional."""

    def __init__(self, in_channels: int, out_channels: int, bn: bool = True, relu: bool = True,
                 norm: str = "batch") -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels)
        self.bn: nn.Module = make_norm(norm, out_channels) if bn else nn.Identity()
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

    def __init__(self, groups: int, in_channels: int, out_channels: int, bn: bool = True, relu: bool = True,
                 norm: str = "batch") -> None:
        super().__init__(groups * in_channels, groups * out_channels, bn=bn, relu=relu, norm=norm)
        mask = torch.block_diag(*[torch.ones(out_channels, in_channels) for _ in range(groups)])
        self.register_buffer("mask", mask, persistent=False)
        with torch.no_grad():
            self.linear.weight.mul_(mask)
            # each branch sees in_channels inputs, not G*in: rescale the default init accordingly
            self.linear.weight.mul_(groups ** 0.5)

    @property
    def weight(self) -> torch.Tensor:
        return self.linear.weight * self.mask


def mlp(in_channels: int, widths: tuple[int, ...], bn: bool = True, norm: str = "batch") -> nn.ModuleList:
    """Stack of :class:`LinearBN` layers with the given output widths."""
    layers = nn.ModuleList()
    for width in widths:
        layers.append(LinearBN(in_channels, width, bn=bn, norm=norm))
        in_channels = width
    return layers


def run(layers: nn.ModuleList, x: torch.Tensor, start: int = 0) -> torch.Tensor:
    for layer in list(layers)[start:]:
        x = layer(x)
    return x
