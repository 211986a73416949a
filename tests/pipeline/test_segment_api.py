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
    for wrong in (np.array([["a", "b", "c"]]), np.zeros((4, 3), bool)):
        with pytest.raises(InputError, match=f"got dtype {wrong.dtype}"):
            api.segment(wrong, model=model_folder)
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


def test_the_api_warns_as_segment_does_of_units_and_coarse_coordinates(model_folder, caplog):
    scan, _, _ = box_room(seed=6, encode=False)
    with caplog.at_level("WARNING", logger="icm3d"):
        api.segment(scan.xyz, model=model_folder)
    assert "too large for metres" not in caplog.text and "stored in steps" not in caplog.text
    with caplog.at_level("WARNING", logger="icm3d"):
        api.segment(scan.xyz[:200].astype(np.float64) * 100.0, model=model_folder)  # centimetres
    assert "too large for metres: if it is in centimetres" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="icm3d"):
        api.segment((scan.xyz[:200] + 1e6).astype(np.float32), model=model_folder)
    assert "float32 and reach 1,000,00" in caplog.text and "steps of about 6 cm" in caplog.text


def test_coarse_float_warning_follows_the_precision_of_the_values():
    from icm3d_cli.pipeline.segment import coarse_float_warning

    near = np.array([[1.0, 2.0, 3.0], [5.0e4, 0.0, 0.0]], np.float32)  # float32 step at 5e4: 4 mm
    assert coarse_float_warning(near) is None
    assert coarse_float_warning(near.astype(np.float64) * 100) is None  # doubles are never coarse here
    far = near * 4  # 2e5: 16 mm steps
    assert "steps of about 2 cm" in coarse_float_warning(far)  # 1.6 cm
    assert coarse_float_warning(far, scale=0.001) is None  # millimetre units: 0.016 mm steps
    assert coarse_float_warning(np.full((3, 3), np.nan, np.float32)) is None
