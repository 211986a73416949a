"""Run checkpoints: a model folder plus what resuming needs, written as one atomic swap.

``checkpoints/<name>/`` holds ``model.safetensors`` + ``config.json`` (a normal model folder, the
resolved training config in its metadata) and ``optimizer.safetensors`` + ``trainer.json`` (Adam
moments, step counts, schedule and run state). Nothing is pickled. The folder is written beside
the old one and swapped in with renames, so an interrupted save leaves the previous checkpoint.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from icm3d_cli.errors import UsageError
from icm3d_cli.model.checkpoint import save_model
from icm3d_cli.model.config import ModelConfig

OPTIMIZER_FILE = "optimizer.safetensors"
TRAINER_FILE = "trainer.json"


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entries in state["state"].items():
        for key, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"{index}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(index), {})[key] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    for index, entries in meta.get("scalars", {}).items():
        state.setdefault(int(index), {}).update(entries)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def save_checkpoint(folder: Path, network: torch.nn.Module, config: ModelConfig, metadata: dict[str, Any],
                    optimizer: torch.optim.Optimizer, trainer: dict[str, Any]) -> Path:
    """Write the checkpoint ``folder`` (replacing an older one only once the new one is complete)."""
    folder = Path(folder)
    new = folder.with_name(folder.name + ".new")
    old = folder.with_name(folder.name + ".old")
    shutil.rmtree(new, ignore_errors=True)
    save_model(new, network, config, metadata)
    tensors, meta = _optimizer_tensors(optimizer)
    save_file(tensors, str(new / OPTIMIZER_FILE))
    (new / TRAINER_FILE).write_text(json.dumps({**trainer, "optimizer": meta}, indent=1) + "\n", encoding="utf-8")
    shutil.rmtree(old, ignore_errors=True)
    if folder.exists():
        folder.rename(old)
    new.rename(folder)
    shutil.rmtree(old, ignore_errors=True)
    return folder


def find_checkpoint(folder: Path) -> Path | None:
    """The checkpoint at ``folder``, or the previous one if a save was interrupted mid-swap."""
    for candidate in (folder, folder.with_name(folder.name + ".old")):
        if (candidate / TRAINER_FILE).is_file():
            return candidate
    return None


def resume_config(run_dir: Path, config: str | None) -> tuple[str | None, str | None]:
    """``(config to read, -c set aside)`` for ``--resume`` of ``run_dir``: the run's own
    ``config.toml`` once the run holds a checkpoint (``--set`` and the options then change keys
    of it; a ``-c`` other than that file is set aside, so a resume never switches data or
    network), else ``config`` as given (the resume then says there is no checkpoint)."""
    own = run_dir / "config.toml"
    if not own.is_file() or find_checkpoint(run_dir / "checkpoints" / "last") is None:
        return config, None
    other = config is not None and Path(config).resolve() != own.resolve()
    return str(own), config if other else None


def load_training_state(folder: Path, network: torch.nn.Module, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Load weights and optimizer state into the given objects; return the trainer record."""
    from icm3d_cli.model.checkpoint import load_model

    found = find_checkpoint(folder)
    if found is None:
        raise UsageError(f"--resume: no checkpoint in {folder}")
    loaded, _ = load_model(found)
    try:
        network.load_state_dict(loaded.state_dict())
    except RuntimeError as e:  # the config's model settings give another network than the run's
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        first = lines[1] if len(lines) > 1 else lines[0] if lines else ""
        raise UsageError(f"--resume: the network in {found} does not fit the settings given ({first.rstrip('.')}); "
                         f"a resumed run keeps the network it began with: leave model keys out of --set, and --data "
                         f"with other classes, or start a new run from it with --init {found}") from None
    trainer = json.loads((found / TRAINER_FILE).read_text(encoding="utf-8"))
    _restore_optimizer(optimizer, load_file(str(found / OPTIMIZER_FILE)), trainer.pop("optimizer"))
    return trainer
