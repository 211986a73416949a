"""evaluate_model's scan preparation (the segmentation itself is tested elsewhere)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import icm3d_cli.pipeline.segment as segment
from icm3d_cli.data.datasets import open_dataset
from icm3d_cli.pipeline.evaluate import evaluate_model
from icm3d_cli.scan import Segmentation


@pytest.mark.parametrize("drop", [False, True])
def test_drop_colour_segments_each_scan_without_its_colours(monkeypatch, drop):
    seen = []

    def no_instances(scan, model, options, workers=None):
        seen.append(scan.rgb)
        n = scan.num_points
        return Segmentation(np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.float32), []), {}

    monkeypatch.setattr(segment, "segment_scan", no_instances)
    classes = list(open_dataset("synthetic:indoor:1", seed=9000).class_names)
    model = SimpleNamespace(class_names=classes, name="m", sha256="0")
    result = evaluate_model(model, "synthetic:indoor:1", drop_colour=drop)
    assert len(seen) == 1 and (seen[0] is None) == drop
    assert result["data"]["colours_dropped"] is drop
    assert result["class_agnostic"]["AP50"] == 0.0
