"""A model's network to TorchScript or ONNX, checked against the eager network.

The exported graph is :class:`FlatNetwork`: inputs ``features (B, N, C)`` float32 followed by the
flat tensors of :meth:`~icm3d_cli.model.neighbours.Neighbourhoods.tensors` (``xyz``,
``level_xyz_*``, ``group_idx_*``, ``interp_idx_*``, ``interp_weight_*``, ``cube_idx``,
``grid_min``, ``cube_size``; index tensors int64), which the caller computes per block as icm3d
does (``compute_neighbourhoods``: the searches are not part of the graph). Outputs are
probabilities: ``cube_score (B, Ns^3)``, ``sem_prob (B, N, classes)`` and ``masks``
(project: ``(B, N, 3, Ns)``; flatten: ``(B, N, Ns^3)``). The batch axis is dynamic in ONNX, and
the ONNX graph keeps only the inputs the network reads (PointNet reads no neighbourhoods but
``cube_idx``; ask the session for its inputs).

The check runs the exported file (TorchScript reloaded; ONNX through onnxruntime) and the eager
network on two sample blocks cut from a random cloud; the file is only written when every output
agrees within ``tolerance`` (absolute).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from icm3d_cli.errors import Icm3dError, UsageError
from icm3d_cli.io.atomic import atomic_path, check_writable

if TYPE_CHECKING:
    import torch

    from icm3d_cli.pipeline.models import Model

OUTPUT_NAMES = ("cube_score", "sem_prob", "masks")
ONNX_OPSET = 17


class ExportCheckError(Icm3dError):
    """The exported network disagrees with the eager one beyond the tolerance (exit 1)."""

    exit_code = 1


def _flat_module(model: Model):
    import torch
    from torch import nn

    from icm3d_cli.model.neighbours import Neighbourhoods
    from icm3d_cli.model.network import predict

    levels = len(model.config.pointnet2.npoints) if model.config.backbone == "pointnet2" else 0

    class FlatNetwork(nn.Module):
        """``(features, *Neighbourhoods.tensors())`` -> ``(cube_score, sem_prob, masks)``."""

        def __init__(self, network: nn.Module) -> None:
            super().__init__()
            self.network = network

        def forward(self, features: torch.Tensor, *tensors: torch.Tensor):
            out = predict(self.network(features, Neighbourhoods.from_tensors(levels, tensors)))
            masks = out.proj if out.proj is not None else out.flat
            return out.cube_score, out.sem_prob, masks

    return FlatNetwork(model.network).eval(), levels


def input_names(levels: int) -> list[str]:
    names = ["features", "xyz"]
    for kind in ("level_xyz", "group_idx", "interp_idx", "interp_weight"):
        names += [f"{kind}_{i}" for i in range(levels)]
    return names + ["cube_idx", "grid_min", "cube_size"]


def sample_inputs(model: Model, seed: int = 0, batch: int = 1) -> tuple[torch.Tensor, ...]:
    """Features and neighbourhood tensors of ``batch`` blocks of a random 1.5 x 1.5 x 2 m cloud."""
    import torch

    from icm3d_cli.data.blocks import tile
    from icm3d_cli.model.neighbours import compute_batch
    from icm3d_cli.scan import Scan

    rng = np.random.default_rng(seed)
    n = 3 * model.blocks.num_points
    scan = Scan(xyz=(rng.random((n, 3)) * [1.5, 1.5, 2.0]).astype(np.float32), rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8))
    _, xyz, features = next(tile(scan, model.blocks, seed=seed).batches(batch))
    nb = compute_batch(list(xyz), model.config)
    return (torch.from_numpy(features), *nb.tensors())


def _run_torchscript(path: Path, inputs: tuple) -> list[np.ndarray]:
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        loaded = torch.jit.load(str(path), map_location="cpu")
    with torch.inference_mode():
        return [t.numpy() for t in loaded(*inputs)]


def _run_onnx(path: Path, inputs: tuple, levels: int) -> list[np.ndarray]:
    try:
        import onnxruntime as ort
    except ImportError:
        raise UsageError("checking an ONNX export needs onnxruntime: pip install 'icm3d[onnx]'") from None
    options = ort.SessionOptions()
    options.log_severity_level = 3  # errors only: its graph-optimiser notes are not for users
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    used = {i.name for i in session.get_inputs()}  # the exporter drops inputs the graph never reads
    feed = {name: t.numpy() for name, t in zip(input_names(levels), inputs) if name in used}
    return list(session.run(list(OUTPUT_NAMES), feed))


def export_network(model: Model, to: str, path: Path, tolerance: float = 1e-4, overwrite: bool = False) -> dict[str, Any]:
    """Write the network of ``model`` as ``to`` (``torchscript`` or ``onnx``) to ``path`` after
    checking it; returns ``{"max_abs_diff": ..., "inputs": [...], "outputs": [...]}``."""
    import torch

    if to not in ("torchscript", "onnx"):
        raise UsageError(f"network export is to torchscript or onnx, not {to!r}")
    if not tolerance > 0:
        raise UsageError(f"--tolerance must be positive, got {tolerance}")
    if model.device.type != "cpu":
        raise UsageError("export the network from a CPU model (--device cpu)")
    if model.config.paradigm == "embed":
        raise UsageError("the embed baseline is not exported (its mean-shift grouping runs outside the network)")
    check_writable(path, overwrite)
    flat, levels = _flat_module(model)
    example = sample_inputs(model, seed=0)
    checks = [example, sample_inputs(model, seed=1, batch=2)]
    with torch.inference_mode():
        expected = [[t.numpy() for t in flat(*inputs)] for inputs in checks]
    names = input_names(levels)
    with atomic_path(path, overwrite) as tmp, warnings.catch_warnings():
        # torch marks torch.jit and the TorchScript-based ONNX exporter deprecated; the
        # torch.export-based ONNX exporter needs onnxscript, which icm3d does not require
        warnings.simplefilter("ignore", DeprecationWarning)
        # the tracer's notes on Python values taken as constants: what they warn of is what the
        # check below measures, on two sample inputs of different batch sizes
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        if to == "torchscript":
            with torch.no_grad():
                traced = torch.jit.trace(flat, example, check_trace=False)
            traced.save(str(tmp))
            run = lambda inputs: _run_torchscript(tmp, inputs)  # noqa: E731
        else:
            try:
                import onnx  # noqa: F401
            except ImportError:
                raise UsageError("ONNX export needs the onnx extra: pip install 'icm3d[onnx]'") from None
            dynamic = {name: {0: "batch"} for name in [*names, *OUTPUT_NAMES]}
            with torch.no_grad():
                torch.onnx.export(flat, example, str(tmp), dynamo=False, input_names=names,
                                  output_names=list(OUTPUT_NAMES), dynamic_axes=dynamic, opset_version=ONNX_OPSET)
            run = lambda inputs: _run_onnx(tmp, inputs, levels)  # noqa: E731
        worst = 0.0
        for inputs, want in zip(checks, expected):
            got = run(inputs)
            for name, a, b in zip(OUTPUT_NAMES, got, want):
                if a.shape != b.shape:
                    raise ExportCheckError(f"exported {name} has shape {a.shape}, the eager network {b.shape}")
                worst = max(worst, float(np.abs(a.astype(np.float64) - b).max()))
        if not worst <= tolerance:
            raise ExportCheckError(f"the exported network differs from the eager one by {worst:.3g} "
                                   f"(> tolerance {tolerance:g}); nothing was written")
    return {"max_abs_diff": worst, "inputs": names, "outputs": list(OUTPUT_NAMES), "format": to}
