"""Naive pure-torch references, for the tests and the benchmark only (never on the hot path).

- Searches with ``cdist`` + ``topk``/``sort`` and a Python-loop farthest-point sampling.
- The textbook forward pass of the network: explicit ``[p_j - c, f_j]`` grouping tensors,
  concatenated interpolation inputs, gathered ``(cubes, K, C)`` means, the full first layer.
"""

from __future__ import annotations

import numpy as np
import torch

from .backbones import FeaturePropagation, PointNet2Backbone, PointNetBackbone, SetAbstraction
from .config import ModelConfig
from .grid import cube_centres, cube_grid
from .heads import CubeScoreHead, run_category_head
from .layers import run
from .network import ICM3DNetwork, NetworkOutputs, outputs_of
from .neighbours import Neighbourhoods


# ------------------------------------------------------------------------------------- searches

def _cdist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact pairwise distances (the matmul shortcut is off: it is not 0 for coincident points)."""
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")


def fps_naive(xyz: torch.Tensor, num: int) -> torch.Tensor:
    """Greedy farthest-point sampling from point 0: ``(num,)`` int64 in selection order."""
    n = xyz.shape[0]
    if num >= n:
        return torch.arange(n).repeat((num + n - 1) // n)[:num]
    chosen = torch.zeros(num, dtype=torch.int64)
    dist = torch.full((n,), float("inf"), dtype=xyz.dtype)
    last = 0
    for i in range(1, num):
        dist = torch.minimum(dist, ((xyz - xyz[last]) ** 2).sum(1))
        last = int(torch.argmax(dist))
        chosen[i] = last
    return chosen


def ball_query_naive(points: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    d = _cdist(centres, points)
    dist, idx = torch.sort(d, dim=1)
    dist, idx = dist[:, :k], idx[:, :k]
    return torch.where(dist <= radius, idx, idx[:, :1])


def three_nn_naive(dense: torch.Tensor, coarse: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dist, idx = torch.topk(_cdist(dense, coarse), 3, dim=1, largest=False)
    recip = 1.0 / (dist + 1e-8)
    return idx, recip / recip.sum(1, keepdim=True)


def knn_naive(points: torch.Tensor, queries: torch.Tensor, k: int) -> torch.Tensor:
    return torch.topk(_cdist(queries, points), k, dim=1, largest=False).indices


def neighbourhoods_naive(xyz_np: np.ndarray, config: ModelConfig) -> Neighbourhoods:
    """Same contents as :func:`.neighbours.compute_neighbourhoods`, computed with pure torch."""
    xyz = torch.from_numpy(np.ascontiguousarray(xyz_np, dtype=np.float32))
    level_xyz, group_idx, interp_idx, interp_weight = [], [], [], []
    if config.backbone == "pointnet2":
        spec = config.pointnet2
        prev = xyz
        for num, radius, k in zip(spec.npoints, spec.radii, spec.nsamples):
            centres = prev[fps_naive(prev, num)]
            group_idx.append(ball_query_naive(prev, centres, radius, k))
            i3, w3 = three_nn_naive(prev, centres)
            interp_idx.append(i3)
            interp_weight.append(w3)
            level_xyz.append(centres)
            prev = centres
    grid_min, cube_size = cube_grid(xyz_np.astype(np.float32), config.num_cubes)
    centres = torch.from_numpy(cube_centres(grid_min, cube_size, config.num_cubes))
    return Neighbourhoods(
        xyz=xyz[None],
        level_xyz=tuple(t[None] for t in level_xyz),
        group_idx=tuple(t[None] for t in group_idx),
        interp_idx=tuple(t[None] for t in interp_idx),
        interp_weight=tuple(t[None] for t in interp_weight),
        cube_idx=knn_naive(xyz, centres, config.cube_neighbours)[None],
        grid_min=torch.from_numpy(grid_min)[None],
        cube_size=torch.from_numpy(cube_size)[None],
    )


# ------------------------------------------------------------------------------- network (unfused)

def _gather(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Batched gather by explicit loop over blocks: ``values (B, N, C)``, ``idx (B, ...)``."""
    return torch.stack([values[b][idx[b]] for b in range(values.shape[0])])


def sa_naive(sa: SetAbstraction, xyz, feats, centres, group_idx) -> torch.Tensor:
    rel = _gather(xyz, group_idx) - centres.unsqueeze(2)
    x = torch.cat([rel, _gather(feats, group_idx)], dim=-1)
    return run(sa.layers, x).max(dim=2).values


def fp_naive(fp: FeaturePropagation, coarse, skip, idx, weight) -> torch.Tensor:
    interp = (_gather(coarse, idx) * weight.unsqueeze(-1)).sum(2)
    return run(fp.layers, torch.cat([interp, skip], dim=-1))


def score_naive(head: CubeScoreHead, feats, cube_idx) -> torch.Tensor:
    pooled = _gather(feats, cube_idx).mean(dim=2)  # (B, Q, C): the gathered tensor the fused code avoids
    if head.use_coords:
        pooled = torch.cat([pooled, head.coords.expand(pooled.shape[0], -1, -1)], dim=-1)
    return run(head.layers, pooled).squeeze(-1)


def backbone_naive(backbone, features, nb: Neighbourhoods) -> torch.Tensor:
    if isinstance(backbone, PointNet2Backbone):
        xyz = [nb.xyz] + list(nb.level_xyz)
        feats = [features]
        for level, sa in enumerate(backbone.sa):
            feats.append(sa_naive(sa, xyz[level], feats[level], xyz[level + 1], nb.group_idx[level]))
        x = feats[-1]
        levels = len(backbone.sa)
        for i, fp in enumerate(backbone.fp):
            t = levels - 1 - i
            x = fp_naive(fp, x, feats[t], nb.interp_idx[t], nb.interp_weight[t])
        return x
    if isinstance(backbone, PointNetBackbone):
        local = run(backbone.local, features)
        glob = run(backbone.global_, local).max(dim=1).values
        x = torch.cat([local, glob.unsqueeze(1).expand(-1, local.shape[1], -1)], dim=-1)
        return run(backbone.seg, x)
    raise TypeError(f"no naive forward for {type(backbone).__name__}")


def forward_naive(network: ICM3DNetwork, features: torch.Tensor, nb: Neighbourhoods) -> NetworkOutputs:
    """The network's forward in textbook form (same parameters, same outputs up to rounding)."""
    feats = backbone_naive(network.backbone, features, nb)
    score = None if network.score is None else score_naive(network.score, feats, nb.cube_idx)
    category, extras = run_category_head(network.category, feats, nb)
    return outputs_of(network.paradigm, category, network.semantic(feats), score, **extras)
