"""Start a training run from the weights of another model folder (fine-tuning).

Rule: a tensor is copied when the other model has one of the same name and shape. The semantic
classifier (the last layer of the semantic head, one row per class) is matched *by class name*:
rows of classes both models know are copied, the rest keep their fresh initialisation. So a model
trained on the synthetic indoor classes can start a ScanNet model: "chair" keeps its row, "box"
is dropped, "otherfurniture" starts fresh. Everything else that differs (another backbone width,
another ``Ns``) starts fresh and is counted in the report.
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
                  fresh_prefixes: tuple[str, ...] = ()) -> tuple[dict[str, torch.Tensor], InitReport]:
    """The target state dict with every matching tensor of ``source`` copied in (pure); tensors
    whose names start with one of ``fresh_prefixes`` are left as they are (a prefix that names no
    tensor is an error: it is a typo)."""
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
        else:
            fresh.append(name)
    matched = tuple(target_classes[i] for i, _ in rows) if classifier else ()
    return out, InitReport(copied, tuple(fresh), matched)


def init_from_model(network: torch.nn.Module, class_names: list[str], model: str,
                    fresh_prefixes: tuple[str, ...] = ()) -> InitReport:
    """Load the weights of the model folder (or shipped model name) ``model`` into ``network``;
    a missing or bad model folder raises ``ModelError`` (exit 4)."""
    from icm3d_cli.model.checkpoint import load_model
    from icm3d_cli.pipeline.models import resolve_model

    source_net, source_config = load_model(resolve_model(model))
    state, report = copy_matching(network.state_dict(), source_net.state_dict(), list(class_names),
                                  list(source_config.class_names), tuple(fresh_prefixes))
    if report.copied == 0:
        raise UsageError(f"run.init_from: {model} shares no tensor with this network (another architecture)")
    network.load_state_dict(state)
    return report
