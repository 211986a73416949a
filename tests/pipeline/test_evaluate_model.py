"""evaluate_model's scan preparation (the segmentation itself is tested elsewhere)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import icm3d_cli.pipeline.segment as segment
from icm3d_cli.data.datasets import open_dataset
from icm3d_cli.pipeline.evaluate import evaluate_model
from icm3d_cli.scan import Segmentation


def no_instances(colours_seen: list):
    """A stand-in for ``segment_scan`` that finds nothing and records each scan's colours."""

    def segment_scan(scan, model, options, workers=None):
        colours_seen.append(scan.rgb)
        n = scan.num_points
        return Segmentation(np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.float32), []), {}

    return segment_scan


def synthetic_model_stand_in(name: str = "m") -> SimpleNamespace:
    """What evaluate_model reads of a model (its classes, name and hash) for synthetic:indoor."""
    return SimpleNamespace(class_names=list(open_dataset("synthetic:indoor:1", seed=9000).class_names), name=name, sha256="0")


@pytest.mark.parametrize("drop", [False, True])
def test_drop_colour_segments_each_scan_without_its_colours(monkeypatch, drop):
    seen: list = []
    monkeypatch.setattr(segment, "segment_scan", no_instances(seen))
    model = synthetic_model_stand_in()
    result = evaluate_model(model, "synthetic:indoor:1", drop_colour=drop)
    assert len(seen) == 1 and (seen[0] is None) == drop
    assert result["data"]["colours_dropped"] is drop
    assert result["class_agnostic"]["AP50"] == 0.0
