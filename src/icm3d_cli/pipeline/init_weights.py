"""Start a training run from the weights of another model folder (fine-tuning).

Rule: a tensor is copied when the other model has one of the same name and shape. The semantic
classifier (the last layer of the semantic head, one row per class) is matched *by class name*:
rows of classes both models know are copied, the rest keep their fresh initialisation. So a model
trained on the synthetic indoor classes can start a ScanNet model: "chair" keeps its row, "box"
is dropped, "otherfurniture" starts fresh. Everything else that differs (another backbone width,
another ``Ns``) starts fresh and is counted in the report.

New input features appended to the source's (``feature_names`` that extend the source model's,
e.g. ``x_grid, y_grid, z_grid`` after the nine defaults): the layers that read the input features
(the first set-abstraction level and the last feature-propagation level of PointNet++, the first
PointNet layer) take them as their last input columns, so those weights are copied into their
leading columns and the new columns start at zero: the fine-tuned network starts out computing
exactly what the source did and learns to use the new inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
import torch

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


def copy_matching(target: dict[str, torch.Tensor], source: dict[str, torch.Tensor],
                  target_classes: list[str], source_classes: list[str],
                  fresh_prefixes: tuple[str, ...] = (), new_inputs: int = 0) -> tuple[dict[str, torch.Tensor], InitReport]:
    """The target state dict with every matching tensor of ``source`` copied in (pure); tensors
    whose names start with one of ``fresh_prefixes`` are left as they are (a prefix that names no
    tensor is an error: it is a typo). ``new_inputs``: input features appended in the target (see
    the module docstring): a 2-D weight with the same rows and exactly that many more columns gets
    the source's weight in its first columns and zeros in the others."""
    for p in fresh_prefixes:
        if not any(name.startswith(p) for name in target):
            raise UsageError(f"run.init_fresh: {p!r} is the start of no tensor name (e.g. 'category.', 'score.', 'backbone.')")
    out = {k: v.clone() for k, v in target.items()}
    prefix = _classifier_prefix(target)
    rows = [(i, source_classes.index(c)) for i, c in enumerate(target_classes) if c in source_classes]
    # the classifier's rows are copied by class when its weight has the same input width in both
    classifier = bool(prefix) and prefix == _classifier_prefix(source) and (prefix + "weight") in source \
        and source[prefix + "weight"].shape[1:] == target[prefix + "weight"].shape[1:] and bool(rows)
    copied, fresh = 0, []
    for name, value in target.items():
        other = None if name.startswith(tuple(fresh_prefixes)) else source.get(name)
        if classifier and name.startswith(prefix) and other is not None:
            for i, j in rows:  # one row (weight) or entry (bias) per class
                out[name][i] = other[j].to(value.dtype)
            copied += 1
        elif other is not None and other.shape == value.shape and not (prefix and name.startswith(prefix)):
            out[name] = other.to(value.dtype).clone()
            copied += 1
        elif new_inputs and other is not None and _grown_inputs(value, other, new_inputs):
            out[name] = torch.cat([other.to(value.dtype), value.new_zeros(value.shape[0], new_inputs)], dim=1)
            copied += 1
        else:
            fresh.append(name)
    matched = tuple(target_classes[i] for i, _ in rows) if classifier else ()
    return out, InitReport(copied, tuple(fresh), matched)


def _grown_inputs(target: torch.Tensor, source: torch.Tensor, new_inputs: int) -> bool:
    return target.dim() == source.dim() == 2 and target.shape[0] == source.shape[0] \
        and target.shape[1] == source.shape[1] + new_inputs


def appended_features(target: tuple[str, ...], source: tuple[str, ...]) -> int:
    """How many input features ``target`` appends to ``source`` (0 if it does not extend it)."""
    target, source = tuple(target), tuple(source)
    return len(target) - len(source) if len(target) > len(source) and target[:len(source)] == source else 0


def init_from_model(network: torch.nn.Module, class_names: list[str], model: str,
                    fresh_prefixes: tuple[str, ...] = (), feature_names: tuple[str, ...] = ()) -> InitReport:
    """Load the weights of the model folder (or shipped model name) ``model`` into ``network``;
    a missing or bad model folder raises ``ModelError`` (exit 4)."""
    from icm3d_cli.model.checkpoint import load_model
    from icm3d_cli.pipeline.models import resolve_model

    source_net, source_config = load_model(resolve_model(model))
    state, report = copy_matching(network.state_dict(), source_net.state_dict(), list(class_names),
                                  list(source_config.class_names), tuple(fresh_prefixes),
                                  appended_features(feature_names, source_config.feature_names))
    if report.copied == 0:
        raise UsageError(f"run.init_from: {model} shares no tensor with this network (another architecture)")
    network.load_state_dict(state)
    return report
