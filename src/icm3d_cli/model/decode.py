"""Decoding one block's predictions into instances (pure functions, torch on CPU).

1. Candidates: cubes with score > ``score_threshold``, at most ``max_candidates`` (the highest), so
   an untrained or confused model cannot blow up the cost. With ``candidates="votes"`` (not in
   the paper) the cube score head is bypassed: every point votes for the cube its category
   outputs point to (the argmax along each axis) if its mask value there is above
   ``mask_threshold`` (a point that lights no cube does not vote: with the centroid head, the
   points it takes for walls and floors), and cubes with at least ``min_points`` votes are the
   candidates, most votes first; the instance score is then the mask's maskness alone. With
   ``vote_radius = r > 0`` a cube's votes are summed over the ``(2r + 1)^3`` cubes around it and
   only the cubes where they peak are candidates (:func:`vote_peaks`): one per cluster of
   predicted centres, so that the scattered centres of one object do not yield several
   overlapping candidates whose masks survive NMS and split the object between them.
2. Soft masks ``(M, N)``: project ``F^x[:, a] * F^y[:, b] * F^z[:, c]``; flatten the cube's column.
3. Binarise at ``mask_threshold``; drop masks with fewer than ``min_points`` points.
4. Instance score = cube score x *maskness* (mean soft value inside the binary mask, as SOLO), so a
   crisp mask outranks a vague one with the same cube score.
5. NMS by mask IoU ranked by instance score: greedy (suppress IoU > ``nms_iou`` with a kept mask) or
   matrix NMS (SOLOv2, linear kernel: scores decayed, kept while >= ``matrix_keep``).
6. Each point goes to the kept instance whose soft mask is highest at it (among the binary masks
   that hold it); instances left with fewer than ``min_points`` points are dropped.
7. Class: the most frequent predicted class among the instance's points.

With ``stuff_ids`` (``ModelConfig.stuff_classes``; not in the paper) the points whose most likely
class is a stuff class (wall, floor) are taken out of every map first (:func:`without_stuff`), as
training leaves them out of the instance targets: they vote for no cube and join no mask, so an
object's mask is not outvoted into a "wall" instance by the wall points it swept up.

``weights (N,)`` (optional) counts each row as that many points: a padded block decoded on its
distinct points with their row multiplicities (:func:`.neighbours.row_multiplicity`) gives the
same instances as the padded rows would (counts, maskness, IoU and votes are sums over rows).

The embed baseline (``Predictions.embed``, not ICM-3D) is decoded instead by mean-shift of the
embeddings (:mod:`.cluster`, radius ``bandwidth``): each cluster of at least ``min_points``
points is an instance, scored by the mean semantic confidence (top class probability) of its
points, since that paradigm has no score of its own; clusters are disjoint, so no NMS.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from .config import ModelConfig
from .network import Predictions


@dataclass(frozen=True)
class DecodeSettings:
    score_threshold: float = 0.3
    mask_threshold: float = 0.5
    min_points: int = 10
    nms_iou: float = 0.3
    nms: str = "greedy"
    max_candidates: int = 500
    matrix_keep: float = 0.1
    candidates: str = "score"
    vote_radius: int = 0
    bandwidth: float = 0.6
    stuff_ids: tuple[int, ...] = ()  # class indices whose points take no instance (ModelConfig.stuff_classes)

    @classmethod
    def from_config(cls, config: ModelConfig, **overrides) -> DecodeSettings:
        """The model's decoding defaults (every field ModelConfig shares by name, and its
        ``stuff_classes`` as indices), then ``overrides``."""
        values = {f.name: getattr(config, f.name) for f in fields(cls) if hasattr(config, f.name)}
        values["stuff_ids"] = config.stuff_ids()
        values.update(overrides)
        return cls(**values)


@dataclass
class BlockInstance:
    """One instance of a block: ``points`` (sorted int64 indices into the block), class, score, and
    the flat index of the cube it came from (-1 for the embed baseline)."""

    points: np.ndarray
    class_id: int
    score: float
    cube: int


def candidate_cubes(cube_score: torch.Tensor, threshold: float, cap: int) -> torch.Tensor:
    """Flat indices of cubes with score > threshold, best first, at most ``cap``."""
    idx = torch.nonzero(cube_score > threshold).squeeze(1)
    if idx.numel() > cap:
        idx = idx[torch.topk(cube_score[idx], cap).indices]
    return idx[torch.argsort(cube_score[idx], descending=True, stable=True)]


def vote_peaks(votes: torch.Tensor, num_cubes: int, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(summed (Ns^3,), peak (Ns^3,) bool)`` of flat-cube ``votes``: ``summed`` are the votes of
    the box of ``(2 radius + 1)^3`` cubes around each cube (clipped at the grid's faces); a cube is
    a peak where the votes weighted by a pyramid over that box (``prod(radius + 1 - |d|)`` at
    offset ``d``) are the largest in the box, so that a tight cluster, whose box sums are equal
    on every cube near it, still peaks at its middle (exact ties: each tied cube is a peak)."""
    grid = votes.to(torch.float64).reshape(1, 1, num_cubes, num_cubes, num_cubes)
    side = 2 * radius + 1
    ramp = radius + 1 - torch.arange(-radius, radius + 1, dtype=torch.float64).abs()
    pyramid = (ramp[:, None, None] * ramp[None, :, None] * ramp[None, None, :])[None, None]
    summed = torch.nn.functional.conv3d(grid, torch.ones_like(pyramid), padding=radius)
    weighted = torch.nn.functional.conv3d(grid, pyramid, padding=radius)
    top = torch.nn.functional.max_pool3d(weighted, side, stride=1, padding=radius)
    return summed.reshape(-1).float(), (weighted >= top).reshape(-1)


def vote_cubes(pred: Predictions, num_cubes: int, min_votes: int, cap: int, mask_threshold: float = 0.0,
               weights: torch.Tensor | None = None, radius: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """``(cubes, votes)``: flat cubes that at least ``min_votes`` points point to (each point's
    argmax cube from its category outputs, counted only where its mask value there is above
    ``mask_threshold``; ``weights (N,)`` counts a row that many times), most votes first, at most ``cap``.
    ``radius > 0``: a cube's votes are those of the box around it (:func:`vote_peaks`) and only
    the cubes where they peak are candidates."""
    if pred.proj is not None:
        peak, arg = pred.proj.float().max(dim=-1)  # (N, 3)
        a, b, c = arg.unbind(-1)
        flat = (a * num_cubes + b) * num_cubes + c
        value = peak.prod(dim=-1)
    elif pred.flat is not None:
        value, flat = pred.flat.float().max(dim=-1)
    else:
        raise ValueError("predictions carry neither project nor flatten masks")
    lit = (value > mask_threshold).float()
    votes = torch.bincount(flat, lit if weights is None else lit * weights, minlength=num_cubes ** 3)
    if radius > 0:
        votes, peak = vote_peaks(votes, num_cubes, radius)
        idx = torch.nonzero((votes >= min_votes) & peak).squeeze(1)
    else:
        idx = torch.nonzero(votes >= min_votes).squeeze(1)
    idx = idx[torch.argsort(votes[idx], descending=True, stable=True)][:cap]
    return idx, votes[idx]


def soft_masks(pred: Predictions, cubes: torch.Tensor, num_cubes: int) -> torch.Tensor:
    """``(M, N)`` soft masks of the given flat cubes (candidate-major: row gathers stay contiguous)."""
    if pred.proj is not None:
        proj = pred.proj.float().permute(1, 2, 0)  # (3, Ns, N)
        a, b, c = cubes // (num_cubes * num_cubes), (cubes // num_cubes) % num_cubes, cubes % num_cubes
        return proj[0].index_select(0, a) * proj[1].index_select(0, b) * proj[2].index_select(0, c)
    if pred.flat is None:
        raise ValueError("predictions carry neither project nor flatten masks")
    return pred.flat.float().index_select(1, cubes).T.contiguous()


def mask_iou(binary: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """IoU matrix ``(M, M)`` of binary masks ``(M, N)`` (points counted ``weights`` times)."""
    m = binary.float()
    inter = (m if weights is None else m * weights) @ m.T
    count = inter.diagonal()
    union = count[:, None] + count[None, :] - inter
    return inter / union.clamp(min=1.0)


def greedy_nms(iou: np.ndarray, threshold: float) -> np.ndarray:
    """Indices kept by greedy NMS; rows/columns of ``iou`` are already ranked best first."""
    m = len(iou)
    suppressed = np.zeros(m, dtype=bool)
    keep = []
    for i in range(m):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > threshold
    return np.asarray(keep, dtype=np.int64)


NMS_CHUNK = 32  # IoU rows computed per matmul in greedy_nms_masks


def greedy_nms_masks(binary: torch.Tensor, threshold: float, order: torch.Tensor | None = None,
                     chunk: int = NMS_CHUNK, weights: torch.Tensor | None = None) -> np.ndarray:
    """:func:`greedy_nms` of binary masks ``(M, N)`` ranked by ``order`` (default: as given, best
    first), without the ``(M, M)`` IoU matrix and without copying the masks into ranked order.
    IoU rows are computed ``chunk`` at a time, for the next masks in rank order that are not yet
    suppressed (one matmul each), and applied greedily in rank order: a typical block (a few kept
    masks among hundreds) computes a chunk or two of rows instead of all M, and a confused model
    that keeps hundreds pays matmuls rather than one matrix-vector product per kept mask. Returns
    positions in the ranking; the same result as the full matrix (0/1 sums are exact in float32;
    so are sums of integer ``weights`` below 2^24)."""
    m = binary.float()
    mw = m if weights is None else m * weights
    total = len(m)
    count = mw.sum(1)
    ranked = torch.arange(total) if order is None else order
    rank_of = torch.empty(total, dtype=torch.long)
    rank_of[ranked] = torch.arange(total)
    suppressed = torch.zeros(total, dtype=torch.bool)
    keep: list[int] = []
    start = 0
    while start < total:
        rest = ranked[start:]
        alive = rest[~suppressed[rest]][:chunk]
        if alive.numel() == 0:
            break
        inter = mw.index_select(0, alive) @ m.T  # (c, M)
        over = inter / (count[alive, None] + count[None, :] - inter).clamp(min=1.0) > threshold
        for row, i in enumerate(alive.tolist()):
            if suppressed[i]:
                continue
            keep.append(int(rank_of[i]))
            suppressed |= over[row]
        start = int(rank_of[alive[-1]]) + 1
    return np.asarray(keep, dtype=np.int64)


def matrix_nms(iou: np.ndarray, scores: np.ndarray, keep_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """SOLOv2 matrix NMS, linear kernel; ranked inputs. Returns (kept indices, decayed scores)."""
    upper = np.triu(iou, k=1)  # upper[i, j]: overlap of j with the better-ranked i
    compensate = upper.max(axis=0)  # how much each i was itself overlapped by better ones
    decay = ((1.0 - upper) / np.maximum(1.0 - compensate[:, None], 1e-6))
    decay = np.where(np.triu(np.ones_like(iou, dtype=bool), k=1), decay, np.inf).min(axis=0)
    decay = np.minimum(np.where(np.isfinite(decay), decay, 1.0), 1.0)
    decayed = scores * decay
    return np.flatnonzero(decayed >= keep_threshold), decayed


def decode_block(pred: Predictions, settings: DecodeSettings, num_cubes: int | None = None,
                 weights: np.ndarray | None = None) -> list[BlockInstance]:
    """Instances of one block from its :class:`Predictions` without batch axis
    (``proj (N, 3, Ns)`` or ``flat (N, Ns^3)``, ``cube_score (Ns^3,)`` -- ``None`` will do for
    ``candidates = "votes"``, which does not read it -- and ``sem_prob (N, C)``), best first.
    ``num_cubes`` defaults to what the prediction shapes imply; ``weights (N,)`` integer row
    counts (module docstring; not used by the embed baseline)."""
    with torch.inference_mode():
        return _decode(pred, settings, num_cubes, None if weights is None else np.asarray(weights))


def decode_embed(pred: Predictions, settings: DecodeSettings) -> list[BlockInstance]:
    """Instances of one block of the embed baseline (mean-shift of ``pred.embed (N, E)``), best first."""
    from .cluster import mean_shift

    labels, _ = mean_shift(pred.embed.float().numpy(), settings.bandwidth)
    sem = pred.sem_prob.float().numpy()
    sem_class, confidence = sem.argmax(axis=1), sem.max(axis=1)
    out = []
    for k in np.unique(labels):
        pts = np.flatnonzero(labels == k)
        if len(pts) < settings.min_points:
            continue
        class_id = int(np.bincount(sem_class[pts], minlength=sem.shape[1]).argmax())
        out.append(BlockInstance(points=pts.astype(np.int64), class_id=class_id, score=float(confidence[pts].mean()), cube=-1))
    out.sort(key=lambda inst: -inst.score)
    return out


def without_stuff(pred: Predictions, stuff_ids: tuple[int, ...]) -> Predictions:
    """One block's predictions with the category maps of the points whose most likely class is
    one of ``stuff_ids`` set to 0: they light no cube, vote for none and fall in no mask."""
    stuff = torch.isin(pred.sem_prob.argmax(dim=-1), torch.tensor(stuff_ids, dtype=torch.long))
    if not bool(stuff.any()):
        return pred
    keep = ~stuff
    return replace(pred, proj=None if pred.proj is None else pred.proj * keep[:, None, None].to(pred.proj.dtype),
                   flat=None if pred.flat is None else pred.flat * keep[:, None].to(pred.flat.dtype))


def _decode(pred: Predictions, settings: DecodeSettings, num_cubes: int | None,
            weights: np.ndarray | None) -> list[BlockInstance]:
    if pred.embed is not None:
        return decode_embed(pred, settings)
    if num_cubes is None:
        num_cubes = pred.proj.shape[-1] if pred.proj is not None else round(pred.flat.shape[-1] ** (1 / 3))
    if settings.stuff_ids:
        pred = without_stuff(pred, settings.stuff_ids)
    w = None if weights is None else torch.from_numpy(weights.astype(np.float32))
    if settings.candidates == "votes":  # cube scores unused (they may be absent: cubes=False inputs)
        cubes, _ = vote_cubes(pred, num_cubes, settings.min_points, settings.max_candidates, settings.mask_threshold, w,
                              settings.vote_radius)
        score = torch.ones(num_cubes ** 3, dtype=torch.float32)
    else:
        if pred.cube_score is None:
            raise ValueError("candidates='score' needs cube scores; the predictions carry none")
        score = pred.cube_score.float()
        cubes = candidate_cubes(score, settings.score_threshold, settings.max_candidates)
    if cubes.numel() == 0:
        return []
    soft = soft_masks(pred, cubes, num_cubes)  # (M, N)
    binary = soft > settings.mask_threshold
    count = binary.sum(1) if w is None else binary.float() @ w
    big = torch.nonzero(count >= settings.min_points).squeeze(1)
    if big.numel() == 0:
        return []
    if big.numel() < len(cubes):
        cubes, soft, binary, count = cubes[big], soft[big], binary[big], count[big]
    maskness = (soft * binary).sum(1) / count if w is None else (soft * binary) @ w / count
    inst_score = score[cubes] * maskness
    order = torch.argsort(inst_score, descending=True, stable=True)
    scores_np = inst_score[order].numpy()  # ranked
    if settings.nms == "matrix":
        keep, scores_np = matrix_nms(mask_iou(binary[order], w).numpy(), scores_np, settings.matrix_keep)
    else:
        keep = greedy_nms_masks(binary, settings.nms_iou, order, weights=w)
    rows = order[torch.from_numpy(keep)]  # kept masks, ranked, as rows of soft / binary
    kept_soft = torch.where(binary[rows], soft[rows], torch.full((), -1.0))  # (K, N)
    best_val, best = kept_soft.max(dim=0)
    owner = torch.where(best_val >= 0, best, torch.full_like(best, -1)).numpy()
    sem_class = pred.sem_prob.argmax(dim=-1).numpy()
    num_classes = pred.sem_prob.shape[-1]
    order_pts = np.argsort(owner, kind="stable")
    bounds = np.searchsorted(owner[order_pts], np.arange(len(keep) + 1))
    out: list[BlockInstance] = []
    for j, k in enumerate(keep):
        pts = np.sort(order_pts[bounds[j] : bounds[j + 1]])
        if (len(pts) if weights is None else int(weights[pts].sum())) < settings.min_points:
            continue
        votes = np.bincount(sem_class[pts], None if weights is None else weights[pts], minlength=num_classes)
        class_id = int(votes.argmax())
        out.append(BlockInstance(points=pts.astype(np.int64), class_id=class_id, score=float(scores_np[k]), cube=int(cubes[rows[j]])))
    out.sort(key=lambda inst: -inst.score)
    return out


def instance_labels(num_points: int, instances: list[BlockInstance]) -> tuple[np.ndarray, np.ndarray]:
    """Per-point ``(instance (N,) int32 1..K or 0, score (N,) float32)`` of decoded instances."""
    label = np.zeros(num_points, np.int32)
    score = np.zeros(num_points, np.float32)
    for k, inst in enumerate(instances, start=1):
        label[inst.points] = k
        score[inst.points] = inst.score
    return label, score
