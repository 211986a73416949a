"""``icm3d export --model``: the network to TorchScript / ONNX, checked against the eager model."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from tests.pipeline.test_segment_models import make_model_folder

runner = CliRunner()


def run(*args):
    return runner.invoke(app, ["--threads", "1", *map(str, args)])


@pytest.fixture(scope="module", params=["batch", "block", "centroid"])
def model(tmp_path_factory, request):
    """A BatchNorm model (folded on export), a per-block-norm one (``BlockNorm`` in the graph) and
    one with the centroid project head (its maps drawn from the block grid inside the graph, and
    each point's place on that grid fed to it: ``centroid_point_xyz``).

    The latter's affine weights are drawn at random, as training leaves them: with the fresh
    all-ones / all-zeros ones, torch's TorchScript-based ONNX exporter merges the identical
    initializers and leaves a dangling name that onnxruntime refuses (export then fails its
    check and writes nothing)."""
    import torch

    from icm3d_cli.model.checkpoint import load_model, save_model

    changes = ({"project_head": "centroid", "centroid_point_xyz": True} if request.param == "centroid"
               else {"norm": request.param})
    folder = make_model_folder(tmp_path_factory.mktemp("m") / "net", candidates=False, seed=3, **changes)
    if request.param == "block":
        net, config = load_model(folder)
        torch.manual_seed(4)
        with torch.no_grad():
            for name, p in net.named_parameters():
                if ".bn." in name:
                    p.uniform_(0.5, 1.5) if name.endswith("weight") else p.uniform_(-0.2, 0.2)
        save_model(folder, net, config, {"note": "random test model"})
    return folder


def eager_and_inputs(model_path, seed=7):
    import torch

    from icm3d_cli.export.network import _flat_module, sample_inputs
    from icm3d_cli.pipeline.models import open_model

    loaded = open_model(model_path)
    inputs = sample_inputs(loaded, seed=seed, batch=3)
    flat, levels = _flat_module(loaded)
    with torch.inference_mode():
        return [t.numpy() for t in flat(*inputs)], inputs, levels


def test_torchscript_export_runs_like_the_eager_network(model, tmp_path):
    import torch

    out = tmp_path / "net.pt"
    result = run("export", "--model", model, "--to", "torchscript", "-o", out)
    assert result.exit_code == 0, result.stderr
    assert "max difference" in result.stderr
    expected, inputs, _ = eager_and_inputs(model)
    scripted = torch.jit.load(str(out))
    with torch.inference_mode():
        got = [t.numpy() for t in scripted(*inputs)]
    for a, b in zip(got, expected):
        assert a.shape == b.shape and np.abs(a - b).max() <= 1e-5
    assert run("export", "--model", model, "--to", "torchscript", "-o", out).exit_code == 2  # exists


def test_onnx_export_runs_in_onnxruntime(model, tmp_path):
    ort = pytest.importorskip("onnxruntime", reason="the onnx extra is not installed")
    from icm3d_cli.export.network import input_names

    out = tmp_path / "net.onnx"
    result = run("export", "--model", model, "--to", "onnx", "-o", out)
    assert result.exit_code == 0, result.stderr
    expected, inputs, levels = eager_and_inputs(model, seed=11)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    used = {i.name for i in session.get_inputs()}
    feed = {n: t.numpy() for n, t in zip(input_names(levels), inputs) if n in used}
    for a, b in zip(session.run(None, feed), expected):  # batch of 3: the batch axis is dynamic
        assert a.shape == b.shape and np.abs(a - b).max() <= 1e-4


def test_an_export_that_disagrees_is_refused_and_not_written(model, tmp_path, monkeypatch):
    from icm3d_cli.export import network

    real = network._run_torchscript
    monkeypatch.setattr(network, "_run_torchscript", lambda path, inputs: [a + 1e-3 for a in real(path, inputs)])
    out = tmp_path / "bad.pt"
    result = run("export", "--model", model, "--to", "torchscript", "-o", out)
    assert result.exit_code == 1 and "differs from the eager one" in result.stderr
    assert not out.exists() and not list(tmp_path.iterdir())
    ok = run("export", "--model", model, "--to", "torchscript", "-o", out, "--tolerance", "1e-2")
    assert ok.exit_code == 0 and out.exists()


def test_network_export_usage_errors(model, tmp_path):
    assert run("export", "--model", model, "--to", "las", "-o", tmp_path / "x").exit_code == 2
    assert run("export", "--model", model, "--to", "onnx").exit_code == 2
    assert run("export", "--model", tmp_path / "none", "--to", "onnx", "-o", tmp_path / "x.onnx").exit_code == 4
