"""The heads on top of the per-point features ``(B, N, F)``; all return logits.

- :class:`ProjectHead`: three branches (x, y, z), each ``len(project_widths)`` hidden layers of
  32 channels and an ``Ns``-wide output, run as block-diagonal matmuls -> ``(B, N, 3, Ns)``.
- :class:`CentroidProjectHead` (``project_head = "centroid"``, not in the paper): the same
  ``(B, N, 3, Ns)`` maps, drawn instead of learnt column by column. A shared MLP gives each point an
  offset to its instance's centre (metres), a half-width per axis (cubes) and an objectness logit;
  the map of axis ``ax`` at column ``a`` is ``min(objectness, s * (half - |u - (a + 0.5)|))`` with
  ``u`` the predicted centre in grid units (:func:`centre_map_logits`), i.e. a soft box of columns
  around the centre, switched off for points of no instance. A point can then light only one run
  of columns per axis, where the paper's head may light any set of them (on real scans the
  synthetic-trained model lit most columns of most points: every mask a blob).
- :class:`FlattenHead`: hidden layers then ``Ns^3`` outputs -> ``(B, N, Ns^3)`` (comparison only).
- :class:`CubeScoreHead`: the mean of the features of the ``Kc`` nearest points of each cube centre
  (``embedding_bag(mode="mean")`` over ``Neighbourhoods.cube_idx``, never a ``(cubes, Kc, F)``
  tensor), optionally concatenated with the cube's normalised grid position, then an MLP ->
  ``(B, Ns^3)``; the last bias starts at ``-log(99)`` (prior score 0.01), so an untrained model
  proposes few cubes and BCE starts near its optimum for the many empty cubes. The first layer is applied per point *before* pooling (a mean commutes with an
  affine map), so the pooling runs on its narrower output.
- :class:`SemanticHead`: MLP -> ``(B, N, num_classes)``.
- :class:`EmbedHead` (the embed-and-cluster baseline, not ICM-3D): MLP -> ``(B, N, embed_dim)``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from .grid import normalised_cube_coords
from .layers import GroupedLinearBN, LinearBN, mlp, run

SCORE_PRIOR = 0.01
CENTROID_SHARPNESS = 4.0  # logit change per cube of distance at the edge of a centroid head's box
MIN_HALF_WIDTH = 0.5  # cubes: the box of a centroid head always spans at least one column


class ProjectHead(nn.Module):
    def __init__(self, in_channels: int, widths: tuple[int, ...], num_cubes: int, norm: str = "batch") -> None:
        super().__init__()
        self.num_cubes = num_cubes
        self.layers = nn.ModuleList([LinearBN(in_channels, 3 * widths[0], norm=norm)])  # each branch sees all features
        for w_in, w_out in zip(widths, widths[1:]):
            self.layers.append(GroupedLinearBN(3, w_in, w_out, norm=norm))
        self.layers.append(GroupedLinearBN(3, widths[-1], num_cubes, bn=False, relu=False))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        b, n, _ = feats.shape
        return run(self.layers, feats).view(b, n, 3, self.num_cubes)


def centre_map_logits(centre: torch.Tensor, half: torch.Tensor, objectness: torch.Tensor, num_cubes: int,
                      sharpness: float = CENTROID_SHARPNESS) -> torch.Tensor:
    """Project-map logits ``(..., 3, Ns)`` of points with predicted centres ``centre (..., 3)`` in
    grid units (cube ``a`` spans ``[a, a + 1)``), box half-widths ``half (..., 3)`` (cubes) and
    objectness logits ``objectness (..., 1)``: ``min(objectness, sharpness * (half - |centre - (a +
    0.5)|))``. The sigmoid of a minimum is the minimum of the sigmoids: a column is on where the
    point is an object's *and* the column lies within ``half`` of its centre (so ``centre = (lo +
    hi + 1) / 2`` and ``half = (hi - lo + 1) / 2`` light exactly columns ``lo..hi``)."""
    columns = torch.arange(num_cubes, device=centre.device, dtype=centre.dtype) + 0.5
    box = sharpness * (half.unsqueeze(-1) - (centre.unsqueeze(-1) - columns).abs())
    return torch.minimum(box, objectness.unsqueeze(-1))


class CentroidProjectHead(nn.Module):
    """``(feats (B, N, F), nb)`` -> ``(proj_logits (B, N, 3, Ns), offset (B, N, 3), objectness (B, N, 1))``.

    ``offset`` is in the block's coordinates (metres): ``nb.xyz + offset`` is the predicted centre
    of the point's instance, put on the block's cube grid (``nb.grid_min``, ``nb.cube_size``); the
    maps are computed in float32 whatever the precision of the layers. In eval mode every
    half-width is widened by ``box_margin`` cubes (``ModelConfig.centroid_box_margin``) and every
    objectness logit of the maps moved by ``objectness_shift`` (``centroid_objectness_shift``; the
    returned objectness stays raw); with
    ``detach_offset`` (``ModelConfig.centroid_detach_offset``) training passes no gradient from the
    maps to the offsets."""

    def __init__(self, in_channels: int, widths: tuple[int, ...], num_cubes: int, norm: str = "batch",
                 box_margin: float = 0.0, detach_offset: bool = False, point_xyz: bool = False,
                 objectness_shift: float = 0.0) -> None:
        super().__init__()
        self.num_cubes = num_cubes
        self.box_margin = box_margin
        self.objectness_shift = objectness_shift
        self.detach_offset = detach_offset
        self.point_xyz = point_xyz
        self.layers = mlp(in_channels + (3 if point_xyz else 0), widths, norm=norm)
        self.layers.append(LinearBN(widths[-1], 7, bn=False, relu=False))  # offset 3, half-width 3, objectness 1
        with torch.no_grad():  # start at offset 0 and a box of half a cube more than the least
            last = self.layers[-1].linear
            last.weight[:3].mul_(0.1)
            last.bias[:3].zero_()
            last.bias[3:6].fill_(math.log(math.expm1(0.5)))  # softplus^-1(0.5)
            last.bias[6].zero_()

    def forward(self, feats: torch.Tensor, nb) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self.point_xyz:
            middle = nb.grid_min + 0.5 * self.num_cubes * nb.cube_size  # (B, 3)
            feats = torch.cat([feats, (nb.xyz - middle[:, None, :]).to(feats.dtype)], dim=-1)
        out = run(self.layers, feats).float()
        offset, objectness = out[..., :3], out[..., 6:7]
        half = F.softplus(out[..., 3:6]) + (MIN_HALF_WIDTH if self.training else MIN_HALF_WIDTH + self.box_margin)
        moved = offset.detach() if self.detach_offset and self.training else offset
        centre = (nb.xyz.float() + moved - nb.grid_min.float()[:, None, :]) / nb.cube_size.float()[:, None, :]
        gate = objectness if self.training or not self.objectness_shift else objectness + self.objectness_shift
        return centre_map_logits(centre, half, gate, self.num_cubes), offset, objectness


class FlattenHead(nn.Module):
    def __init__(self, in_channels: int, widths: tuple[int, ...], num_cubes: int, norm: str = "batch") -> None:
        super().__init__()
        self.layers = mlp(in_channels, widths, norm=norm)
        self.layers.append(LinearBN(widths[-1], num_cubes ** 3, bn=False, relu=False))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return run(self.layers, feats)


class MeanPool(torch.autograd.Function):
    """``out[m] = mean_k values[idx[m, k]]`` for ``values (R, C)``, ``idx (M, K)``: the forward of
    ``embedding_bag(mode="mean")``, with a faster backward for training. torch's own (its dense
    backward) took two to three times as long here for the cube pool (8,000 cubes x 32 neighbours per
    block); this one sorts the indices once and sums each row's gradient with ``embedding_bag``
    over the transposed bags."""

    @staticmethod
    def forward(ctx, values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(idx)
        ctx.rows = values.shape[0]
        return F.embedding_bag(idx, values, mode="mean")

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (idx,) = ctx.saved_tensors
        flat = idx.reshape(-1)
        order = torch.argsort(flat)
        bag_of = torch.div(order, idx.shape[1], rounding_mode="floor")  # the output row of each sorted entry
        counts = torch.bincount(flat, minlength=ctx.rows)
        starts = torch.cumsum(counts, 0) - counts
        return F.embedding_bag(bag_of, grad.contiguous(), starts, mode="sum") / idx.shape[1], None


class CubeScoreHead(nn.Module):
    def __init__(self, in_channels: int, widths: tuple[int, ...], num_cubes: int, cube_coords: bool,
                 norm: str = "batch") -> None:
        super().__init__()
        self.in_channels = in_channels
        self.use_coords = cube_coords
        self.layers = mlp(in_channels + (3 if cube_coords else 0), widths, norm=norm)
        self.layers.append(LinearBN(widths[-1], 1, bn=False, relu=False))
        with torch.no_grad():  # prior: about 1 % of cubes hold an instance (RetinaNet-style bias init)
            self.layers[-1].linear.bias.fill_(-math.log((1 - SCORE_PRIOR) / SCORE_PRIOR))
        self.register_buffer("coords", torch.from_numpy(normalised_cube_coords(num_cubes)), persistent=False)

    def pool(self, values: torch.Tensor, cube_idx: torch.Tensor) -> torch.Tensor:
        """Mean of ``values (B, N, C)`` over each cube's neighbours ``cube_idx (B, Q, K)`` -> ``(B, Q, C)``."""
        b, n, c = values.shape
        q = cube_idx.shape[1]
        offsets = (torch.arange(b, device=cube_idx.device) * n).view(b, 1, 1)
        rows = (cube_idx + offsets).reshape(b * q, cube_idx.shape[2])
        if torch.is_grad_enabled() and values.requires_grad:
            return MeanPool.apply(values.reshape(b * n, c), rows).view(b, q, c)
        return F.embedding_bag(rows, values.reshape(b * n, c), mode="mean").view(b, q, c)

    def forward(self, feats: torch.Tensor, cube_idx: torch.Tensor) -> torch.Tensor:
        first = self.layers[0]
        w = first.weight
        c = self.in_channels
        x = self.pool(F.linear(feats, w[:, :c]), cube_idx)  # (B, Q, C1)
        if self.use_coords:
            x = x + F.linear(self.coords.to(x.dtype), w[:, c:], first.bias)
        else:
            x = x + first.bias
        x = run(self.layers, first.post(x), start=1)
        return x.squeeze(-1)


class SemanticHead(nn.Module):
    def __init__(self, in_channels: int, widths: tuple[int, ...], num_classes: int, norm: str = "batch") -> None:
        super().__init__()
        self.layers = mlp(in_channels, widths, norm=norm)
        self.layers.append(LinearBN(widths[-1] if widths else in_channels, num_classes, bn=False, relu=False))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return run(self.layers, feats)


class EmbedHead(SemanticHead):
    """The same per-point MLP, with ``embed_dim`` outputs that are embeddings, not class logits."""


def run_category_head(head: nn.Module, feats: torch.Tensor, nb) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``(category tensor, extras)``: the head's main output, and for the centroid head its
    ``offset`` and ``objectness`` (which only the losses read)."""
    if isinstance(head, CentroidProjectHead):
        proj, offset, objectness = head(feats, nb)
        return proj, {"offset": offset, "objectness": objectness}
    return head(feats), {}


def build_category_head(config: ModelConfig) -> nn.Module:
    """The instance head of the paradigm: project, flatten, or the embedding of the baseline."""
    if config.paradigm == "embed":
        return EmbedHead(config.feature_channels, config.embed_widths, config.embed_dim, config.norm)
    if config.paradigm == "project" and config.project_head == "centroid":
        return CentroidProjectHead(config.feature_channels, config.project_widths, config.num_cubes, config.norm,
                                   config.centroid_box_margin, config.centroid_detach_offset, config.centroid_point_xyz,
                                   config.centroid_objectness_shift)
    if config.paradigm == "project":
        return ProjectHead(config.feature_channels, config.project_widths, config.num_cubes, config.norm)
    return FlattenHead(config.feature_channels, config.flatten_widths, config.num_cubes, config.norm)
