"""Start a training run from the weights of another model folder (fine-tuning).

Rule: a tensor is copied when the other model has one of the same name and shape. The semantic
classifier (the last layer of the semantic head, one row per class) is matched *by class name*:
rows of classes both models know are copied, the rest keep their fresh initialisation. So a model
trained on the synthetic indoor classes can start a ScanNet model: "chair" keeps its row, "box"
is dropped, "otherfurniture" starts fresh. Everything else that differs (another backbone width,
another ``Ns``) starts fresh and is counted in the report.

Input features that differ (``feature_names``, e.g. ``x_grid, y_grid, z_grid`` added, or
``r, g, b`` dropped with ``blocks.use_rgb = false``): the layers that read the input features
(the first set-abstraction level and the last feature-propagation level of PointNet++, the first
PointNet layer) take them as their last input columns, so their columns are matched *by feature
name*. A feature the source lacks gets a zero column: the network starts out computing exactly
what the source did and learns to use it. A feature the target lacks is dropped, its column
times the value the source saw for it when a scan lacked it (colours: ``NO_COLOUR``) added to
the layer's bias: the network starts out computing what the source computed on scans without
that feature (features with no such value are dropped alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from icm3d_cli.data.blocks import NO_COLOUR
from icm3d_cli.errors import UsageError

SEMANTIC_CLASSIFIER = "semantic.layers.{last}.linear."


@dataclass(frozen=True)
class InitReport:
    copied: int
    fresh: tuple[str, ...]
    classes_matched: tuple[str, ...]

    def describe(self, source: str) -> str:
        fresh = f"; fresh: {len(self.fresh)} ({', '.join(self.fresh[:3])}{', …' if len(self.fresh) > 3 else ''})" if self.fresh else ""
        return (f"initialised from {source}: {self.copied} tensors copied, "
                f"{len(self.classes_matched)} classes matched by name{fresh}")


def _classifier_prefix(state: dict[str, torch.Tensor]) -> str | None:
    layers = sorted({int(k.split(".")[2]) for k in state if k.startswith("semantic.layers.")})
    return SEMANTIC_CLASSIFIER.format(last=layers[-1]) if layers else None


# what a block's feature holds when its scan lacks it (data.blocks.block_features)
ABSENT_VALUE = {"r": NO_COLOUR, "g": NO_COLOUR, "b": NO_COLOUR}


@dataclass(frozen=True)
class FeatureChange:
    """The input features of the target and of the source network, in column order."""

    target: tuple[str, ...]
    source: tuple[str, ...]

    @property
    def changed(self) -> bool:
        return tuple(self.target) != tuple(self.source)

    def fits(self, target: torch.Tensor, source: torch.Tensor) -> bool:
        """Whether two 2-D weights are the same input layer read with each side's features
        as their last columns (same rows, same leading columns)."""
        lead = target.shape[1] - len(self.target) if target.dim() == 2 else -1
        return self.changed and target.dim() == source.dim() == 2 and target.shape[0] == source.shape[0] \
            and lead >= 0 and source.shape[1] - len(self.source) == lead

    def remap(self, target: torch.Tensor, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(weight, bias_shift)``: the target weight with the source's columns by feature name
        (zeros for new features), and what the dropped features added to each output."""
        lead = target.shape[1] - len(self.target)
        src = source.to(target.dtype)
        out = target.new_zeros(target.shape)
        out[:, :lead] = src[:, :lead]
        for j, name in enumerate(self.target):
            if name in self.source:
                out[:, lead + j] = src[:, lead + self.source.index(name)]
        shift = target.new_zeros(target.shape[0])
        for i, name in enumerate(self.source):
            if name not in self.target and name in ABSENT_VALUE:
                shift += src[:, lead + i] * ABSENT_VALUE[name]
        return out, shift


def copy_matching(target: dict[str, torch.Tensor], source: dict[str, torch.Tensor],
                  target_classes: list[str], source_classes: list[str],
                  fresh_prefixes: tuple[str, ...] = (), features: FeatureChange | None = None
                  ) -> tuple[dict[str, torch.Tensor], InitReport]:
    """The target state dict with every matching tensor of ``source`` copied in (pure); tensors
    whose names start with one of ``fresh_prefixes`` are left as they are (a prefix that names no
    tensor is an error: it is a typo). ``features``: the two sides' input features when they
    differ (see the module docstring): a 2-D weight that :meth:`FeatureChange.fits` gets the
    source's columns by feature name, and its layer's bias what the dropped features added."""
    for p in fresh_prefixes:
        if not any(name.startswith(p) for name in target):
            raise UsageError(f"run.init_fresh: {p!r} is the start of no tensor name (e.g. 'category.', 'score.', 'backbone.')")
    out = {k: v.clone() for k, v in target.items()}
    prefix = _classifier_prefix(target)
    rows = [(i, source_classes.index(c)) for i, c in enumerate(target_classes) if c in source_classes]
    # the classifier's rows are copied by class when its weight has the same input width in both
    classifier = bool(prefix) and prefix == _classifier_prefix(source) and (prefix + "weight") in source \
        and source[prefix + "weight"].shape[1:] == target[prefix + "weight"].shape[1:] and bool(rows)
    copied, fresh, shifts = 0, [], {}
    for name, value in target.items():
        other = None if name.startswith(tuple(fresh_prefixes)) else source.get(name)
        if classifier and name.startswith(prefix) and other is not None:
            for i, j in rows:  # one row (weight) or entry (bias) per class
                out[name][i] = other[j].to(value.dtype)
            copied += 1
        elif other is not None and other.shape == value.shape and not (prefix and name.startswith(prefix)):
            out[name] = other.to(value.dtype).clone()
            copied += 1
        elif features is not None and other is not None and name.endswith("weight") and features.fits(value, other):
            out[name], shifts[name[: -len("weight")] + "bias"] = features.remap(value, other)
            copied += 1
        else:
            fresh.append(name)
    for bias, shift in shifts.items():
        if bias in out and out[bias].shape == shift.shape:
            out[bias] = out[bias] + shift
    matched = tuple(target_classes[i] for i, _ in rows) if classifier else ()
    return out, InitReport(copied, tuple(fresh), matched)


def init_from_model(network: torch.nn.Module, class_names: list[str], model: str,
                    fresh_prefixes: tuple[str, ...] = (), feature_names: tuple[str, ...] = ()) -> InitReport:
    """Load the weights of the model folder (or shipped model name) ``model`` into ``network``;
    a missing or bad model folder raises ``ModelError`` (exit 4)."""
    from icm3d_cli.model.checkpoint import load_model
    from icm3d_cli.pipeline.models import resolve_model

    source_net, source_config = load_model(resolve_model(model, option="--init"))
    change = FeatureChange(tuple(feature_names), tuple(source_config.feature_names)) if feature_names else None
    state, report = copy_matching(network.state_dict(), source_net.state_dict(), list(class_names),
                                  list(source_config.class_names), tuple(fresh_prefixes), change)
    if report.copied == 0:
        raise UsageError(f"run.init_from: {model} shares no tensor with this network (another architecture)")
    network.load_state_dict(state)
    return report
