"""The ICM-3D network (backbone + heads), its outputs, and inference helpers.

``forward`` returns logits only; :func:`predict` turns them into probabilities; losses live in
:mod:`.losses` and decoding in :mod:`.decode` (forward, loss and predict kept apart).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, fields

import torch
from torch import nn

from .backbones import build_backbone
from .config import ModelConfig
from .heads import CubeScoreHead, SemanticHead, build_category_head, run_category_head
from .neighbours import Neighbourhoods

PRECISIONS = ("fp32", "bf16")


@dataclass
class NetworkOutputs:
    """Logits of a batch of ``B`` blocks of ``N`` points.

    - ``sem_logits (B, N, num_classes)``.
    - ``score_logits (B, Ns^3)``: cube scores, flat cube order (``None`` for the embed baseline,
      and where the neighbourhoods hold no cube table: ``compute_neighbourhoods(cubes=False)``).
    - ``proj_logits (B, N, 3, Ns)`` (project paradigm, else ``None``): axis ``0/1/2`` = x/y/z.
    - ``flat_logits (B, N, Ns^3)`` (flatten paradigm, else ``None``): column ``a*Ns^2 + b*Ns + c``.
    - ``embed (B, N, embed_dim)`` (embed baseline, else ``None``): per-point embeddings.
    - ``offset (B, N, 3)`` and ``objectness (B, N, 1)`` (``project_head = "centroid"``, else
      ``None``): each point's predicted offset to its instance's centre (metres) and the logit of
      its being in an instance; the losses read them, the decoder only ``proj_logits``.
    """

    sem_logits: torch.Tensor
    score_logits: torch.Tensor | None = None
    proj_logits: torch.Tensor | None = None
    flat_logits: torch.Tensor | None = None
    embed: torch.Tensor | None = None
    offset: torch.Tensor | None = None
    objectness: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.sem_logits.shape[0]


@dataclass
class Predictions:
    """Probabilities (float32), same layouts as :class:`NetworkOutputs`: ``proj``/``flat`` sigmoid,
    ``cube_score`` sigmoid, ``sem_prob`` softmax over classes, ``embed`` as it came."""

    sem_prob: torch.Tensor
    cube_score: torch.Tensor | None = None
    proj: torch.Tensor | None = None
    flat: torch.Tensor | None = None
    embed: torch.Tensor | None = None

    def select(self, i: int) -> Predictions:
        """Block ``i`` without the batch axis (what :func:`.decode.decode_block` takes)."""
        return self.map(lambda t: t[i])

    def map(self, fn) -> Predictions:
        """The same predictions with ``fn`` applied to every tensor present."""
        return Predictions(**{f.name: None if getattr(self, f.name) is None else fn(getattr(self, f.name))
                              for f in fields(self)})


class ICM3DNetwork(nn.Module):
    """``features (B, N, in_channels)`` + :class:`Neighbourhoods` -> :class:`NetworkOutputs`."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.paradigm = config.paradigm
        self.backbone = build_backbone(config)
        channels = config.feature_channels
        self.category = build_category_head(config)
        # the embed baseline has no cubes, hence no cube score head
        self.score = None if config.paradigm == "embed" else CubeScoreHead(
            channels, config.score_widths, config.num_cubes, config.score_cube_coords, config.norm)
        self.semantic = SemanticHead(channels, config.semantic_widths, config.num_classes, config.norm)

    def forward(self, features: torch.Tensor, nb: Neighbourhoods) -> NetworkOutputs:
        feats = self.backbone(features, nb)
        category, extras = run_category_head(self.category, feats, nb)
        scored = self.score is not None and nb.cube_idx.shape[1] > 0
        return outputs_of(self.paradigm, category, self.semantic(feats),
                          self.score(feats, nb.cube_idx) if scored else None, **extras)


def outputs_of(paradigm: str, category: torch.Tensor, sem_logits: torch.Tensor,
               score_logits: torch.Tensor | None, **extras: torch.Tensor) -> NetworkOutputs:
    """The heads' tensors under the names of their paradigm (``extras``: ``offset``,
    ``objectness`` of the centroid head)."""
    return NetworkOutputs(
        sem_logits=sem_logits,
        score_logits=score_logits,
        proj_logits=category if paradigm == "project" else None,
        flat_logits=category if paradigm == "flatten" else None,
        embed=category if paradigm == "embed" else None,
        **extras,
    )


def build_network(config: ModelConfig) -> ICM3DNetwork:
    return ICM3DNetwork(config)


def predict(outputs: NetworkOutputs) -> Predictions:
    """Probabilities from logits (always float32)."""
    sigmoid = lambda t: None if t is None else torch.sigmoid(t.float())  # noqa: E731
    return Predictions(
        sem_prob=torch.softmax(outputs.sem_logits.float(), dim=-1),
        cube_score=sigmoid(outputs.score_logits),
        proj=sigmoid(outputs.proj_logits),
        flat=sigmoid(outputs.flat_logits),
        embed=None if outputs.embed is None else outputs.embed.float(),
    )


def precision_context(precision: str, device: torch.device | str = "cpu") -> contextlib.AbstractContextManager:
    """``fp32``: nothing; ``bf16``: autocast matmuls to bfloat16 (AMX/AVX512-BF16 CPUs run them
    several times faster; reductions and the outputs stay float32)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)


def cast_inputs(features: torch.Tensor, nb: Neighbourhoods, dtype: torch.dtype) -> tuple[torch.Tensor, Neighbourhoods]:
    """Features and the float tensors of ``nb`` (coordinates, weights) in ``dtype``; indices untouched."""
    if features.dtype == dtype:
        return features, nb
    return features.to(dtype), nb.cast(dtype)


def infer(network: nn.Module, features: torch.Tensor, nb: Neighbourhoods, precision: str = "fp32") -> Predictions:
    """Inference of a batch (no autograd; call ``network.eval()`` or use :func:`.fold.to_inference`).

    ``precision="bf16"`` autocasts a float32 network; a network already cast to bfloat16
    (``to_inference(net, dtype=torch.bfloat16)``) runs in pure bf16 with ``precision="fp32"`` or
    ``"bf16"`` alike, its inputs cast to match.
    """
    dtype = next(network.parameters()).dtype
    features, nb = cast_inputs(features, nb, dtype)
    if dtype != torch.float32:
        precision = "fp32"  # already reduced precision: no autocast on top
    with torch.inference_mode(), precision_context(precision, features.device):
        return predict(network(features, nb))
