"""Per-point backbones: PointNet++ (SSG) and PointNet, chosen by name from :data:`BACKBONES`.

Both take ``features (B, N, C)`` and a :class:`~.neighbours.Neighbourhoods` and return per-point
features ``(B, N, F)``. The forward passes are plain gathers, matmuls and reductions over the
precomputed indices (no numpy, no data-dependent Python branches).

Two exact rewrites keep them fast on a CPU (:mod:`.reference` computes the textbook form and the
tests check both agree):

- **Set abstraction**: the first layer acts on ``[p_j - c, f_j]`` for every neighbour ``j`` of
  centre ``c``. Being linear, it equals ``(W_x p_j + W_f f_j) - W_x c + b``: the bracket is computed
  once per *source point* and gathered, instead of once per (centre, neighbour) pair.
- **Feature propagation**: the first layer acts on ``[interp(g), s]``; interpolation is linear, so
  ``W_g`` is applied to the coarse features *before* interpolating (``embedding_bag`` with
  per-sample weights) and ``W_s s`` is added afterwards.
- **PointNet**: the global part of the first segmentation layer is computed once per block.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from .layers import mlp, run
from .neighbours import Neighbourhoods


def gather_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``values (B, N, C)``, ``idx (B, ...)`` per-block indices -> ``(B, ..., C)``."""
    b, n, c = values.shape
    offsets = (torch.arange(b, device=idx.device) * n).view((b,) + (1,) * (idx.dim() - 1))
    flat = values.reshape(b * n, c).index_select(0, (idx + offsets).reshape(-1))
    return flat.view(idx.shape + (c,))


def interpolate(values: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted sum of 3 coarse neighbours: ``values (B, S, C)``, ``idx/weight (B, M, 3)`` -> ``(B, M, C)``."""
    b, s, c = values.shape
    m = idx.shape[1]
    offsets = (torch.arange(b, device=idx.device) * s).view(b, 1, 1)
    out = F.embedding_bag(
        (idx + offsets).reshape(b * m, idx.shape[2]),
        values.reshape(b * s, c),
        per_sample_weights=weight.reshape(b * m, idx.shape[2]).to(values.dtype),
        mode="sum",
    )
    return out.view(b, m, c)


class SetAbstraction(nn.Module):
    """Ball-query grouping + shared MLP + max-pool (one PointNet++ SSG level)."""

    def __init__(self, in_channels: int, widths: tuple[int, ...], norm: str = "batch") -> None:
        super().__init__()
        self.in_channels = in_channels
        self.layers = mlp(3 + in_channels, widths, norm=norm)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, centres: torch.Tensor, group_idx: torch.Tensor) -> torch.Tensor:
        first = self.layers[0]
        w = first.weight
        w_xyz = w[:, :3]
        per_point = F.linear(feats, w[:, 3:]) + F.linear(xyz, w_xyz)  # (B, N, C1)
        per_centre = F.linear(centres, w_xyz) - first.bias  # (B, S, C1)
        x = gather_points(per_point, group_idx) - per_centre.unsqueeze(2)  # (B, S, K, C1)
        x = run(self.layers, first.post(x), start=1)
        return x.amax(dim=2)


class FeaturePropagation(nn.Module):
    """3-NN interpolation of coarse features + skip connection + shared MLP."""

    def __init__(self, coarse_channels: int, skip_channels: int, widths: tuple[int, ...], norm: str = "batch") -> None:
        super().__init__()
        self.coarse_channels = coarse_channels
        self.layers = mlp(coarse_channels + skip_channels, widths, norm=norm)

    def forward(self, coarse: torch.Tensor, skip: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        first = self.layers[0]
        w = first.weight
        cc = self.coarse_channels
        x = interpolate(F.linear(coarse, w[:, :cc]), idx, weight) + F.linear(skip, w[:, cc:], first.bias)
        return run(self.layers, first.post(x), start=1)


class PointNet2Backbone(nn.Module):
    """PointNet++ single-scale grouping, segmentation layout (SA levels, then FP levels back up).

    Level 0 features are the block's input features; the last FP level has the input features as
    its skip connection, so the output has one feature vector per block point.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        spec = config.pointnet2
        self.sa = nn.ModuleList()
        channels = [config.in_channels]
        for widths in spec.sa_mlps:
            self.sa.append(SetAbstraction(channels[-1], widths, config.norm))
            channels.append(widths[-1])
        self.fp = nn.ModuleList()
        coarse = channels[-1]
        levels = len(spec.sa_mlps)
        for i, widths in enumerate(spec.fp_mlps):
            self.fp.append(FeaturePropagation(coarse, channels[levels - 1 - i], widths, config.norm))
            coarse = widths[-1]
        self.out_channels = spec.out_channels

    def forward(self, features: torch.Tensor, nb: Neighbourhoods) -> torch.Tensor:
        xyz = [nb.xyz] + list(nb.level_xyz)
        feats = [features]
        for level, sa in enumerate(self.sa):
            feats.append(sa(xyz[level], feats[level], xyz[level + 1], nb.group_idx[level]))
        x = feats[-1]
        levels = len(self.sa)
        for i, fp in enumerate(self.fp):
            target = levels - 1 - i
            x = fp(x, feats[target], nb.interp_idx[target], nb.interp_weight[target])
        return x


class PointNetBackbone(nn.Module):
    """PointNet segmentation: local MLP, global max-pooled MLP, segmentation MLP on [local, global]."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        spec = config.pointnet
        self.local = mlp(config.in_channels, spec.local, norm=config.norm)
        self.global_ = mlp(spec.local[-1], spec.global_, norm=config.norm)
        self.local_channels = spec.local[-1]
        self.seg = mlp(spec.local[-1] + spec.global_[-1], spec.seg, norm=config.norm)
        self.out_channels = spec.out_channels

    def forward(self, features: torch.Tensor, nb: Neighbourhoods) -> torch.Tensor:
        local = run(self.local, features)
        glob = run(self.global_, local).amax(dim=1)  # (B, G)
        first = self.seg[0]
        w = first.weight
        lc = self.local_channels
        x = F.linear(local, w[:, :lc]) + F.linear(glob, w[:, lc:], first.bias).unsqueeze(1)
        return run(self.seg, first.post(x), start=1)


BACKBONES: dict[str, type[nn.Module]] = {
    "pointnet2": PointNet2Backbone,
    "pointnet": PointNetBackbone,
}


def build_backbone(config: ModelConfig) -> nn.Module:
    return BACKBONES[config.backbone](config)
