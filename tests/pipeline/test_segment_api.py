"""The public Python API (``icm3d_cli.api``): load_model + segment on plain arrays."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli import api
from icm3d_cli.errors import InputError, ModelError, UsageError
from tests.pipeline.test_segment_models import box_room, model_folder, oracle_model  # noqa: F401 (fixture)


pytestmark = pytest.mark.usefixtures("one_thread")


def test_segment_arrays_with_a_loaded_model(tmp_path):
    scan, gt, _ = box_room(seed=5)
    oracle = oracle_model(tmp_path)
    seg = api.segment(scan.xyz, scan.rgb, model=oracle)
    assert len(seg.instance) == len(gt) and seg.instance.dtype == np.int32
    assert len(seg.instances) == len(np.unique(gt[gt > 0]))
    # float colours in 0-1 are taken as such; the result does not change
    again = api.segment(scan.xyz.astype(np.float32), scan.rgb / 255.0, model=oracle)
    assert (again.instance == seg.instance).all()


def test_segment_by_model_path_loads_once(model_folder):
    scan, _, _ = box_room(seed=6, encode=False)
    seg = api.segment(scan.xyz, model=model_folder, score_threshold=0.5)
    assert (seg.instance > 0).all()
    assert len(api._CACHE) >= 1
    cached = dict(api._CACHE)
    api.segment(scan.xyz[:500], model=str(model_folder))
    assert api._CACHE == cached  # the same model object, not loaded again
    model = api.load_model(model_folder)
    assert model.class_names[0] == "floor"


def test_bad_arrays_and_options_raise_icm3d_errors(model_folder, tmp_path):
    with pytest.raises(InputError):
        api.segment(np.zeros((4, 2)), model=model_folder)
    with pytest.raises(InputError):
        api.segment(np.zeros((0, 3)), model=model_folder)
    with pytest.raises(InputError, match="rgb"):
        api.segment(np.zeros((4, 3)), np.zeros((3, 3)), model=model_folder)
    with pytest.raises(UsageError):
        api.segment(np.zeros((4, 3)), model=model_folder, nms_iou=3.0)
    with pytest.raises(UsageError, match="unknown segment option 'no_such_option'; the options are: block_size"):
        api.segment(np.zeros((4, 3)), model=model_folder, no_such_option=1)
    for bad, kind in ((dict(score_threshold="x"), "a number"), (dict(min_points=2.5), "a whole number"),
                      (dict(pad_blocks="yes"), "true or false"), (dict(stride=True), "a number")):
        with pytest.raises(UsageError, match=f"{next(iter(bad))} must be {kind}, got"):
            api.segment(np.zeros((4, 3)), model=model_folder, **bad)
    with pytest.raises(ModelError):
        api.load_model(tmp_path / "absent")
