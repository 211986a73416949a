"""Model folders: ``model.safetensors`` (weights only) + ``config.json`` (how to rebuild it).

``config.json``::

    {"format": "icm3d-model", "format_version": 1,
     "config": {...ModelConfig.to_dict()...},
     "weights": {"file": "model.safetensors", "sha256": "...", "num_tensors": 123, "dtype": "float32"},
     "metadata": {...whatever the caller passed: training provenance, metrics...}}

Loading never unpickles and never runs code from the folder: the weights are parsed by
``safetensors`` (a JSON header + raw buffers), then checked against the network rebuilt from the
config (same tensor names, shapes and dtypes) and against the recorded SHA-256, and only then
copied into the network. Any failure raises :class:`~icm3d_cli.errors.ModelError` with a message
that says what is wrong.

``weights.dtype`` ``"float16"`` (``save_model(..., weights_dtype="float16")``) stores the floating
tensors at half size; they are checked as float16 and widened to float32 when loaded. A missing
``dtype`` means float32 (folders written before the field existed).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from icm3d_cli.errors import ModelError
from icm3d_cli.io.atomic import write_bytes_atomic

from .config import ConfigError, ModelConfig
from .network import ICM3DNetwork, build_network

FORMAT = "icm3d-model"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
WEIGHT_DTYPES = {"float32": torch.float32, "float16": torch.float16}


def save_model(folder: str | Path, network: torch.nn.Module, config: ModelConfig,
               extra_metadata: dict[str, Any] | None = None, weights_dtype: str = "float32") -> Path:
    """Write ``folder/model.safetensors`` and ``folder/config.json``; returns the folder.

    ``network`` must be the un-folded training network of ``config`` (its state dict is what
    :func:`load_model` expects). ``extra_metadata`` must be JSON-serialisable. ``weights_dtype``:
    ``float32`` or ``float16`` (floating tensors stored at half size).
    """
    if weights_dtype not in WEIGHT_DTYPES:
        raise ValueError(f"weights_dtype must be one of {', '.join(WEIGHT_DTYPES)}, got {weights_dtype!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = {name: t.detach().to("cpu").contiguous() for name, t in network.state_dict().items()}
    expected = build_network(config).state_dict()
    if set(state) != set(expected) or any(state[k].shape != expected[k].shape for k in expected):
        raise ModelError("network does not match its config (tensor names or shapes differ); is it folded?")
    store = WEIGHT_DTYPES[weights_dtype]
    state = {k: t.to(store) if t.is_floating_point() else t for k, t in state.items()}
    if not all(torch.isfinite(t).all() for t in state.values() if t.is_floating_point()):
        raise ModelError(f"the weights do not fit {weights_dtype} (values beyond its range); save them as float32")
    blob = st_save(state, metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config.to_dict(),
        "weights": {"file": WEIGHTS_FILE, "sha256": hashlib.sha256(blob).hexdigest(), "num_tensors": len(state),
                    "dtype": weights_dtype},
        "metadata": extra_metadata or {},
    }
    text = json.dumps(doc, indent=2, sort_keys=False) + "\n"
    write_bytes_atomic(folder / WEIGHTS_FILE, blob, overwrite=True)
    write_bytes_atomic(folder / CONFIG_FILE, text.encode("utf-8"), overwrite=True)
    return folder


def read_model_config(folder: str | Path) -> tuple[ModelConfig, dict[str, Any]]:
    """The :class:`ModelConfig` and the whole parsed ``config.json`` of a model folder."""
    folder = Path(folder)
    path = folder / CONFIG_FILE
    if not folder.is_dir():
        raise ModelError("not a model folder (expected a folder with model.safetensors and config.json)", folder)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        run = " (a training run? its model folders are checkpoints/best and checkpoints/last)" \
            if (Path(folder) / "checkpoints").is_dir() else ""
        raise ModelError(f"missing {CONFIG_FILE}{run}", folder) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{CONFIG_FILE} is not valid JSON: {exc}", folder) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelError(f"{CONFIG_FILE} is not an icm3d model config (format must be {FORMAT!r})", folder)
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelError(f"model format version {version!r} is not supported (this icm3d reads {FORMAT_VERSION})", folder)
    try:
        config = ModelConfig.from_dict(doc.get("config"))
        config.stuff_ids()
    except ConfigError as exc:
        raise ModelError(f"{CONFIG_FILE}: {exc}", folder) from None
    return config, doc


def load_model(folder: str | Path, device: torch.device | str = "cpu") -> tuple[ICM3DNetwork, ModelConfig]:
    """Rebuild the network of a model folder (eval mode) and return it with its config."""
    folder = Path(folder)
    config, doc = read_model_config(folder)
    path = folder / WEIGHTS_FILE
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"cannot read {WEIGHTS_FILE}: {exc.strerror or exc}", folder) from None
    try:
        state = st_load(blob)
    except (SafetensorError, ValueError, RuntimeError, OverflowError) as exc:
        hint = " (it looks like a pickle/torch.save file, which icm3d never loads)" if blob[:2] in (b"PK", b"\x80\x02", b"\x80\x04", b"\x80\x05") else ""
        raise ModelError(f"{WEIGHTS_FILE} is not a valid safetensors file{hint}: {exc}", folder) from None
    dtype_name = (doc.get("weights") or {}).get("dtype", "float32")
    if not isinstance(dtype_name, str) or dtype_name not in WEIGHT_DTYPES:
        raise ModelError(f"{CONFIG_FILE}: weights.dtype {dtype_name!r} is not one of {', '.join(WEIGHT_DTYPES)}", folder)
    stored = WEIGHT_DTYPES[dtype_name]
    network = build_network(config)
    expected = {k: t.to(stored) if t.is_floating_point() else t for k, t in network.state_dict().items()}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} tensors (first: {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected tensors (first: {unexpected[0]})")
        raise ModelError(f"weights do not match config.json: {', '.join(parts)}", folder)
    for name, ref in expected.items():
        got = state[name]
        if got.shape != ref.shape or got.dtype != ref.dtype:
            raise ModelError(f"weights do not match config.json: {name} is {tuple(got.shape)} {got.dtype}, "
                             f"the config needs {tuple(ref.shape)} {ref.dtype}", folder)
    recorded = (doc.get("weights") or {}).get("sha256")
    if recorded is not None and recorded != hashlib.sha256(blob).hexdigest():
        raise ModelError(f"{WEIGHTS_FILE} does not match the checksum in {CONFIG_FILE} (modified or corrupted)", folder)
    if not all(torch.isfinite(t).all() for t in state.values() if t.is_floating_point()):
        raise ModelError(f"{WEIGHTS_FILE} holds non-finite values", folder)
    network.load_state_dict({k: t.float() if t.is_floating_point() else t for k, t in state.items()}, strict=True)
    return network.to(device).eval(), config
