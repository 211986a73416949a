"""Losses of ICM-3D: ``L = w_score L_score + w_category L_cate + w_semantic L_sem`` (+ ``w_bce L_proj``, off by default).

- ``L_cate`` (Dice over the columns of positive categories only):
  project: for each axis the mean over its positive columns of ``1 - 2 sum(F G) / (sum F^2 + sum G^2)``,
  summed over the three axes; flatten: the same mean over the positive flat cubes. ``F`` are the
  sigmoid outputs of all ``N`` points of the block, ``G`` the targets. A block without instances
  contributes 0; the batch value is the mean over blocks.
- ``L_score``: binary cross-entropy (from logits) over all ``Ns^3`` cubes, mean over the batch;
  ``score_pos_weight`` can up-weight the few positive cubes (default 1, the paper's plain BCE).
- ``L_sem``: softmax cross-entropy over points, label -1 ignored.
- ``L_proj`` (not in the paper; weight ``category_bce``, default 0 = the paper's loss): binary
  cross-entropy (from logits) of the project maps against the per-point targets over *every*
  column, mean over points, axes and columns, then over blocks. Dice only sees the columns of the
  block's positive cubes, so a point's values at the other columns are never trained and the
  maps may light them freely; on real scans the synthetic-trained model lights most of the 20
  columns of most points (``bench/diagnose_blocks.py``), which makes every mask a blob. Logged as
  ``category_bce`` when its weight is above 0. Tried at weight 1 (docs/BENCHMARKS.md,
  "Diagnosis"): fewer columns lit, masks no better separated.
- ``L_offset`` and ``L_obj`` (the centroid head only, ``project_head = "centroid"``; weights
  ``offset`` and ``objectness``): the L1 distance (metres, summed over x, y, z) between each
  instance point's predicted and true offset to its instance's centroid, mean over the instance
  points of the batch (PointGroup's offset loss without its direction term), and the binary
  cross-entropy of the objectness logit against "the point is in an instance", mean over points.
  With ``offset_beta`` > 0 (metres) the offset term is the smooth L1 (Huber) loss instead, per
  axis ``0.5 e^2 / beta`` for ``|e| < beta`` and ``|e| - 0.5 beta`` beyond: L1's gradient has the
  same size for every point, so it drives each offset to the *median* of what the point's
  features allow, and with many small objects in a block that median is about 0 in x and y (the
  offsets learnt there stayed at 0, docs/BENCHMARKS.md); under Huber the pull grows with the
  error, towards the mean (which helped a little on its own and not beside the other terms).
  Dice trains the drawn maps only where a box edge lies near a positive column; the offset loss
  gives every instance point a dense target from the first step.
- ``ignore_unlabelled`` (default false: every row counts, unlabelled ones as background): rows
  with no class (semantic -1) and no instance are left out of Dice's sums, the project BCE and
  the objectness mean, as the semantic term leaves them out. Counted as background, points that
  nobody annotated (8 % of the ScanNet scans here, many of them on objects) teach the instance
  heads that what they look like is no object.
- The embed baseline (not ICM-3D) puts the discriminative loss of De Brabandere et al. (2017), as
  ASIS uses it (the seed paper's Eq. (1)-(2)), in the ``category`` slot and has no score term:
  ``L_var = mean_k mean_{i in k} [||mu_k - e_i|| - delta_v]_+^2``,
  ``L_dist = mean_{a != b} [2 delta_d - ||mu_a - mu_b||]_+^2``, ``L_reg = mean_k ||mu_k||``,
  ``L = L_var + L_dist + embed_reg L_reg`` over the labelled points of each block.

Everything is computed in float32 whatever the precision of the outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .network import NetworkOutputs
from .targets import BlockTargets

DICE_EPS = 1e-6


@dataclass(frozen=True)
class LossWeights:
    score: float = 1.0
    category: float = 1.0
    semantic: float = 1.0
    score_pos_weight: float = 1.0
    category_bce: float = 0.0
    # the centroid head's extra terms (ignored by the other heads)
    offset: float = 1.0
    objectness: float = 1.0
    offset_beta: float = 0.0  # metres; 0: plain L1, else smooth L1 (Huber) with this transition
    # leave unlabelled rows (semantic -1, no instance) out of the instance terms (Dice, the
    # project BCE, objectness) as the semantic term does, instead of counting them as background
    ignore_unlabelled: bool = False
    # embed baseline: margins of the discriminative loss (ASIS: 0.5 and 1.5) and its regulariser
    delta_v: float = 0.5
    delta_d: float = 1.5
    embed_reg: float = 0.001

    def __post_init__(self) -> None:
        if self.offset_beta < 0:
            raise ValueError(f"loss.offset_beta: must be >= 0 (metres; 0 is plain L1), got {self.offset_beta}")


def dice_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = DICE_EPS) -> torch.Tensor:
    """Mean over columns of ``1 - 2 sum F G / (sum F^2 + sum G^2 + eps)``; ``pred/target (N, P)``."""
    if pred.shape[1] == 0:
        return pred.sum() * 0.0
    inter = (pred * target).sum(dim=0)
    denom = (pred * pred).sum(dim=0) + (target * target).sum(dim=0) + eps
    return (1.0 - 2.0 * inter / denom).mean()


def discriminative_loss(embed: torch.Tensor, instance: torch.Tensor, delta_v: float, delta_d: float,
                        reg: float) -> torch.Tensor:
    """Discriminative loss of one block: ``embed (N, E)``, ``instance (N,)`` (0 = none, ignored)."""
    labelled = instance > 0
    if not bool(labelled.any()):
        return embed.sum() * 0.0
    e = embed[labelled].float()
    _, inverse = torch.unique(instance[labelled], return_inverse=True)
    k = int(inverse.max()) + 1
    counts = torch.bincount(inverse, minlength=k).float()
    mu = torch.zeros(k, e.shape[1], dtype=e.dtype, device=e.device).index_add_(0, inverse, e) / counts[:, None]
    pull = (torch.linalg.vector_norm(e - mu[inverse], dim=1) - delta_v).clamp(min=0) ** 2
    var = (torch.zeros(k, dtype=e.dtype, device=e.device).index_add_(0, inverse, pull) / counts).mean()
    if k > 1:
        d = torch.linalg.vector_norm(mu[:, None, :] - mu[None, :, :], dim=-1)
        off = ~torch.eye(k, dtype=torch.bool, device=e.device)
        dist = ((2 * delta_d - d[off]).clamp(min=0) ** 2).mean()
    else:
        dist = e.sum() * 0.0
    return var + dist + reg * torch.linalg.vector_norm(mu, dim=1).mean()


def annotated(target: BlockTargets) -> torch.Tensor:
    """``(N,)`` bool: rows with a class or an instance (what ``ignore_unlabelled`` keeps)."""
    return (target.semantic >= 0) | (target.instance > 0)


def counted_rows(target: BlockTargets, weights: LossWeights) -> torch.Tensor | None:
    """Rows the instance terms count: every row (``None``), or with ``weights.ignore_unlabelled``
    the indices of the annotated rows."""
    if not weights.ignore_unlabelled:
        return None
    return torch.nonzero(annotated(target)).squeeze(1)


def category_loss_block(outputs: NetworkOutputs, b: int, target: BlockTargets,
                        weights: LossWeights = LossWeights()) -> torch.Tensor:
    if outputs.embed is not None:
        return discriminative_loss(outputs.embed[b], target.instance, weights.delta_v, weights.delta_d, weights.embed_reg)
    rows = counted_rows(target, weights)
    pick = (lambda t: t) if rows is None else (lambda t: t.index_select(0, rows))  # noqa: E731
    if outputs.proj_logits is not None:
        prob = torch.sigmoid(pick(outputs.proj_logits[b].float()))  # (N, 3, Ns)
        proj_target = pick(target.proj)
        total = prob.sum() * 0.0
        for ax in range(3):
            cols = torch.nonzero(target.axis_positive[ax]).squeeze(1)
            total = total + dice_loss(prob[:, ax, cols], proj_target[:, ax, cols])
        return total
    if outputs.flat_logits is None:
        raise ValueError("outputs carry neither project nor flatten logits")
    prob = torch.sigmoid(pick(outputs.flat_logits[b].float().index_select(1, target.flat_cols)))
    return dice_loss(prob, pick(target.flat_col_targets))


def compute_losses(outputs: NetworkOutputs, targets: list[BlockTargets], weights: LossWeights = LossWeights()) -> dict[str, torch.Tensor]:
    """Loss terms of a batch: ``{"score", "category", "semantic", "total"}`` (scalars, float32),
    plus ``"category_bce"`` when ``weights.category_bce > 0`` (project paradigm) and ``"offset"``,
    ``"objectness"`` for the centroid head.

    ``targets[b]`` belongs to block ``b`` of ``outputs``; targets must be on the outputs' device.
    """
    batch = outputs.batch_size
    if len(targets) != batch:
        raise ValueError(f"{len(targets)} targets for a batch of {batch}")
    category = torch.stack([category_loss_block(outputs, b, t, weights) for b, t in enumerate(targets)]).mean()
    if outputs.score_logits is None:  # the embed baseline
        score = outputs.sem_logits.sum() * 0.0
    else:
        score_target = torch.stack([t.score for t in targets])
        pos_weight = None
        if weights.score_pos_weight != 1.0:
            pos_weight = torch.tensor(weights.score_pos_weight, device=score_target.device)
        score = F.binary_cross_entropy_with_logits(outputs.score_logits.float(), score_target, pos_weight=pos_weight)
    sem_target = torch.stack([t.semantic for t in targets]).reshape(-1)
    logits = outputs.sem_logits.float().reshape(sem_target.shape[0], -1)
    if bool((sem_target >= 0).any()):
        semantic = F.cross_entropy(logits, sem_target, ignore_index=-1)
    else:
        semantic = logits.sum() * 0.0
    total = weights.score * score + weights.category * category + weights.semantic * semantic
    terms = {"score": score, "category": category, "semantic": semantic}
    if weights.category_bce > 0 and outputs.proj_logits is not None:
        terms["category_bce"] = torch.stack([
            _bce_rows(outputs.proj_logits[b].float(), t.proj, counted_rows(t, weights)) for b, t in enumerate(targets)
        ]).mean()
        total = total + weights.category_bce * terms["category_bce"]
    if outputs.offset is not None:
        terms["offset"], terms["objectness"] = centroid_losses(outputs, targets, weights.offset_beta,
                                                               weights.ignore_unlabelled)
        total = total + weights.offset * terms["offset"] + weights.objectness * terms["objectness"]
    return {**terms, "total": total}


def _bce_rows(logits: torch.Tensor, target: torch.Tensor, rows: torch.Tensor | None) -> torch.Tensor:
    """Mean BCE from logits over ``rows`` (all rows when ``None``; 0 when there are none)."""
    if rows is not None:
        if rows.numel() == 0:
            return logits.sum() * 0.0
        logits, target = logits.index_select(0, rows), target.index_select(0, rows)
    return F.binary_cross_entropy_with_logits(logits, target)


def centroid_losses(outputs: NetworkOutputs, targets: list[BlockTargets],
                    offset_beta: float = 0.0, ignore_unlabelled: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_offset, L_obj)`` of the centroid head (module docstring); ``offset_beta`` 0 is L1;
    ``ignore_unlabelled``: the objectness mean leaves unlabelled rows out."""
    offset = outputs.offset.float()
    in_instance = torch.stack([t.instance > 0 for t in targets])  # (B, N)
    true_offset = torch.stack([t.offset for t in targets])
    if offset_beta > 0:
        error = F.smooth_l1_loss(offset, true_offset, reduction="none", beta=offset_beta).sum(-1)
    else:
        error = (offset - true_offset).abs().sum(-1)
    count = in_instance.sum()
    l_offset = (error * in_instance).sum() / count.clamp(min=1)
    obj_logits = outputs.objectness.float().squeeze(-1)
    if not ignore_unlabelled:
        return l_offset, F.binary_cross_entropy_with_logits(obj_logits, in_instance.float())
    rows = torch.nonzero(torch.stack([annotated(t) for t in targets]).reshape(-1)).squeeze(1)
    return l_offset, _bce_rows(obj_logits.reshape(-1), in_instance.float().reshape(-1), rows)
