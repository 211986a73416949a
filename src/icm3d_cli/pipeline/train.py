"""The training loop: blocks in, checkpoints, metrics and curves out (``icm3d train``).

Run folder layout::

    RUN/config.toml            the resolved configuration
    RUN/metrics.jsonl          one JSON line per log step ("train") and per validation ("val")
    RUN/curves.png             loss terms and validation metrics over steps
    RUN/checkpoints/last/      model folder + optimizer state (see pipeline.checkpoints)
    RUN/checkpoints/best/      the same, at the best validation metric

Determinism: training sample ``i`` depends only on ``(seed, i)`` (pipeline.train_data), the
learning rate only on the step, and the network's initial weights on the seed, so a run resumed
from ``last`` ends where the uninterrupted run would. Under ``torchrun`` each rank takes its share
of every global batch and DDP averages the gradients; only rank 0 writes.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from icm3d_cli.config import TrainConfig, to_toml
from icm3d_cli.errors import Icm3dError, Terminated, UsageError
from icm3d_cli.signals import interrupts_deferred
from icm3d_cli.pipeline.checkpoints import find_checkpoint, load_training_state, save_checkpoint

if TYPE_CHECKING:
    from icm3d_cli.data.datasets import Dataset

Log = Callable[[str], None]


@dataclass
class TrainState:
    step: int = 0
    best: float | None = None
    best_step: int | None = None
    seconds: float = 0.0
    last_val: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Distributed:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _distributed(device: torch.device) -> Distributed:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size())


def learning_rate(config: TrainConfig, step: int) -> float:
    o = config.optim
    return o.lr * o.lr_decay ** (step // max(o.lr_decay_steps, 1))


def _datasets(config: TrainConfig):
    from icm3d_cli.data.datasets import open_dataset, split_by_room

    d = config.data
    train = open_dataset(d.train, seed=d.synthetic_seed)
    if d.val:
        val = open_dataset(d.val, seed=d.val_synthetic_seed)
        if tuple(val.class_names) != tuple(train.class_names):
            raise UsageError(f"--val {d.val}: its classes differ from those of --data {d.train}")
    elif d.val_rooms or d.val_fraction > 0:
        train, val = split_by_room(train, d.val_fraction, config.run.seed, list(d.val_rooms) or None)
    else:
        val = None
    if len(train) == 0:
        raise UsageError(f"--data {d.train}: no training scans left after the validation split")
    mix = open_dataset(d.mix, seed=d.synthetic_seed) if d.mix else None
    return train, val, mix


def _mix_summary(mix, class_names: tuple[str, ...], share: float) -> str:
    """One log line: what the mix-in adds and which of its classes training ignores."""
    from icm3d_cli.data.classes import class_mapping

    ignored = [c for c, dest in class_mapping(mix.class_names, class_names).items() if dest is None]
    text = f"mixing in {mix.spec}: {len(mix)} scans, {share:.0%} of the blocks"
    return text + (f"; its classes {', '.join(ignored)} are no class here (-1)" if ignored else "")


def freeze_batchnorm_statistics(network: torch.nn.Module) -> None:
    """Put every BatchNorm layer of a network in training mode back in eval mode: it normalises
    with its running statistics and leaves them as they are (``optim.freeze_batchnorm``)."""
    for module in network.modules():
        if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):  # noqa: SLF001 - the BatchNorm base
            module.eval()


def frozen_modules(network: torch.nn.Module, train_only: tuple[str, ...]) -> list[torch.nn.Module]:
    """``optim.train_only``: every parameter whose name starts with none of the prefixes stops
    taking gradients; returns the layers left with no trainable parameter, which training keeps
    in eval mode so that their BatchNorm statistics stay as they are too. Refuses prefixes that
    name no parameter (a typo would otherwise freeze the whole network)."""
    names = [name for name, _ in network.named_parameters()]
    unknown = [p for p in train_only if not any(n.startswith(p) for n in names)]
    if unknown:
        heads = sorted({n.split(".")[0] + "." for n in names})
        raise UsageError(f"optim.train_only: {', '.join(unknown)} names no parameter (the network's parts: {', '.join(heads)})")
    for name, parameter in network.named_parameters():
        parameter.requires_grad_(name.startswith(train_only))
    own = [(m, list(m.parameters(recurse=False))) for m in network.modules()]
    return [m for m, params in own if params and not any(p.requires_grad for p in params)]


def _value_at(metrics: dict[str, Any], dotted: str) -> float | None:
    node: Any = metrics
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise UsageError(f"validation.best_metric: no metric {dotted!r} in the evaluate output")
        node = node[part]
    return None if node is None else float(node)


def validate(network: torch.nn.Module, config: TrainConfig, scans: list, class_names: list[str],
             stuff: frozenset[str], device: torch.device) -> dict[str, Any]:
    """Segment the validation scans with the current weights and evaluate them (every metric)."""
    from icm3d_cli.metrics import EvalScan, evaluate
    from icm3d_cli.model.fold import to_inference
    from icm3d_cli.pipeline.models import Model, block_config_for
    from icm3d_cli.pipeline.segment import segment_scan

    model = Model(network=to_inference(network), config=config.model, blocks=block_config_for(config.model),
                  name="(training)", folder=Path("."), sha256="", device=device, precision="fp32", metadata={})
    evals = []
    for scan in scans:
        seg, _ = segment_scan(scan, model)
        evals.append(EvalScan(scan.instance, scan.semantic, seg.instance, seg.semantic, seg.score, name=str(scan.source)))
    exclude = [c for c in class_names if c in stuff]
    return evaluate(evals, class_names, exclude, config.validation.min_points)


def _append_jsonl(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record) + "\n")


def _truncate_log(path: Path, step: int) -> None:
    """On resume, drop log lines from beyond the checkpoint (they will be produced again), and a
    line cut off by a killed run (it was not written whole)."""
    if not path.exists():
        return
    records = [(ln, _record(ln)) for ln in path.read_text(encoding="utf-8").splitlines()]
    keep = [ln for ln, record in records if record is not None and record.get("step", 0) <= step]
    path.write_text("".join(ln + "\n" for ln in keep), encoding="utf-8")


def _record(line: str) -> dict[str, Any] | None:
    """One ``metrics.jsonl`` line as a dict; None for a blank, cut-off or foreign line."""
    try:
        record = json.loads(line)
    except ValueError:
        return None
    return record if isinstance(record, dict) else None


def validation_line(val: "Dataset", names: list[str]) -> str:
    """The log line naming what validation scores: the scans (a few), and how many of the held-out
    ones ``validation.max_scans`` left out."""
    shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
    left = f"; {len(val) - len(names)} more held out, left out by validation.max_scans" if len(val) > len(names) else ""
    return f"validation: {len(names)} scan{'s' if len(names) != 1 else ''} of {val.spec} ({shown}){left}"


def _has_validation_at(path: Path, step: int) -> bool:
    """Whether ``metrics.jsonl`` records a validation at ``step`` (a finished run's last one)."""
    if not path.is_file():
        return False
    records = (_record(line) or {} for line in path.read_text(encoding="utf-8").splitlines())
    return any(r.get("kind") == "val" and r.get("step") == step for r in records)


def _stop_workers(batches: object) -> None:
    """Shut a DataLoader iterator's worker processes down now (the exception being raised keeps
    the iterator alive in its traceback, so dropping the name would not)."""
    shutdown = getattr(batches, "_shutdown_workers", None)
    if callable(shutdown):
        shutdown()


def _param_checksum(network: torch.nn.Module) -> torch.Tensor:
    """Per-parameter sums (float64): a fingerprint of the weights to compare across ranks. BatchNorm
    running statistics are left out: each rank updates its own in its last forward pass."""
    return torch.stack([p.detach().double().sum() for p in network.parameters()])


def train(config: TrainConfig, run_dir: Path, resume: bool = False, device: str = "cpu",
          progress: Callable[[int, int, dict[str, float]], None] | None = None, log: Log = print,
          command: str = "") -> TrainState:
    """Train ``config`` into ``run_dir``; returns the final state."""
    from icm3d_cli.io.atomic import check_out_dir
    from icm3d_cli.model.losses import compute_losses
    from icm3d_cli.model.network import build_network
    from icm3d_cli.pipeline.models import resolve_device
    from icm3d_cli.pipeline.train_data import BlockDataset, ScanFailure, check_metres, collate
    from icm3d_cli.render import plot_curves

    dev = resolve_device(device)
    dist = _distributed(dev)
    run_dir = Path(run_dir)
    check_out_dir(run_dir)  # before the data is read: a run folder that cannot be one is exit 2
    train_ds, val_ds, mix_ds = _datasets(config)
    config = config.with_data_classes(train_ds.class_names)
    o = config.optim
    if o.batch_size % dist.world:
        raise UsageError(f"optim.batch_size={o.batch_size} must be a multiple of the {dist.world} processes")
    last_dir, best_dir = run_dir / "checkpoints" / "last", run_dir / "checkpoints" / "best"
    metrics_path = run_dir / "metrics.jsonl"
    # a run is there once it has a checkpoint: a start that failed before one (bad data, say)
    # leaves a folder that a fresh start may reuse and --resume cannot
    if dist.main and not resume and find_checkpoint(last_dir) is not None:
        raise UsageError(f"{run_dir} already holds a run: pass --resume to continue it, or choose another -o")
    if resume and find_checkpoint(last_dir) is None:
        raise UsageError(f"--resume: {last_dir} holds no checkpoint")

    torch.manual_seed(config.run.seed)
    network = build_network(config.model).to(dev)
    optimizer = torch.optim.Adam(network.parameters(), lr=o.lr, weight_decay=o.weight_decay)
    state = TrainState()
    if config.run.init_from and not resume:  # before the run folder exists: a bad --init leaves none
        from icm3d_cli.pipeline.init_weights import init_from_model

        log(init_from_model(network, list(config.model.class_names), config.run.init_from, config.run.init_fresh,
                            config.model.feature_names).describe(config.run.init_from))
    keep_frozen = frozen_modules(network, o.train_only) if o.train_only else []
    if resume:  # before the run's config.toml is rewritten: a checkpoint that does not fit leaves it as it was
        record = load_training_state(last_dir, network, optimizer)
        state = TrainState(record["step"], record.get("best"), record.get("best_step"), record.get("seconds", 0.0),
                           record.get("last_val", {}))
    if dist.main:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.toml").write_text(to_toml(config.to_dict()), encoding="utf-8")
        if not resume and metrics_path.exists():  # left by a start that saved no checkpoint
            metrics_path.unlink()
    if resume:
        if dist.main:
            _truncate_log(metrics_path, state.step)
        log(f"resuming at step {state.step}")
    train_net = network
    if dist.world > 1:
        train_net = torch.nn.parallel.DistributedDataParallel(network)

    per_rank = o.batch_size // dist.world
    indices = [s * o.batch_size + j for s in range(state.step, o.steps) for j in range(o.batch_size) if j % dist.world == dist.rank]
    dataset = BlockDataset(train_ds, config, o.steps * o.batch_size, mix=mix_ds)
    if mix_ds is not None:
        log(_mix_summary(mix_ds, train_ds.class_names, config.data.mix_share))
    workers = max(config.run.workers, 0)
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(dataset, indices), batch_size=per_rank, shuffle=False, num_workers=workers,
        collate_fn=collate, worker_init_fn=_worker_init if workers else None,
        multiprocessing_context="spawn" if workers else None, persistent_workers=False,
    )
    val_scans = []
    if val_ds is not None and dist.main and config.validation.every > 0:
        refs = sorted(val_ds.scenes, key=lambda r: r.name)[: config.validation.max_scans]
        val_scans = [check_metres(ref.load(), ref.name) for ref in refs]
        log(validation_line(val_ds, [ref.name for ref in refs]))
    metadata = {"training": {"command": command, "data": config.data.train, "val": config.data.val or "(split of data)",
                             "config": config.to_dict()}}
    if mix_ds is not None:
        metadata["training"]["mix"] = {"data": config.data.mix, "share": config.data.mix_share}

    def checkpoint(folder: Path) -> None:
        meta = {"training": {**metadata["training"], "step": state.step, "seconds": round(state.seconds, 1),
                             "validation": state.last_val}}
        save_checkpoint(folder, network, config.model, meta, optimizer,
                        {"step": state.step, "best": state.best, "best_step": state.best_step,
                         "seconds": state.seconds, "last_val": state.last_val})

    def run_validation() -> None:
        if not val_scans:
            return
        t0 = time.perf_counter()
        result = validate(network, config, val_scans, list(config.model.class_names), val_ds.stuff, dev)
        value = _value_at(result, config.validation.best_metric)
        state.last_val = {k: result["class_agnostic"][k] for k in ("AP", "AP50", "AP25", "mCov", "mPrec", "mRec")}
        state.last_val.update(mAP=result["scannet"]["mAP"], mIoU=result["semantic"]["mIoU"])
        _append_jsonl(metrics_path, {"kind": "val", "step": state.step, "seconds": round(time.perf_counter() - t0, 2),
                                     "metric": config.validation.best_metric, "value": value, **state.last_val})
        log(f"step {state.step}: validation {config.validation.best_metric} = "
            f"{'undefined' if value is None else f'{value:.3f}'}")  # metrics.jsonl keeps every digit
        if value is not None and (state.best is None or value > state.best):
            state.best, state.best_step = value, state.step
            checkpoint(best_dir)

    finished = resume and state.step >= o.steps and _has_validation_at(metrics_path, state.step)
    if finished:
        log(f"the run had already ended at step {state.step} (pass a larger --steps to go on)")
        if dist.world > 1:
            torch.distributed.destroy_process_group()
        return state
    t_start = time.perf_counter() - state.seconds
    t_log, since_log = time.perf_counter(), 0
    sums: dict[str, float] = {}
    from icm3d_cli.pipeline.helper_process import starting_helpers

    with starting_helpers():  # the loader's worker processes start here, with Ctrl-C left to this one
        batches = iter(loader)
    interrupted, failure = False, None
    try:
        if config.run.init_from and not resume:
            if dist.main:
                run_validation()  # the starting model's figures: `best` is never worse than the start
            if dist.world > 1 and config.validation.every > 0:
                torch.distributed.barrier()  # as after every validation: the ranks start together
        for step, batch in zip(range(state.step, o.steps), batches):
            if isinstance(batch, ScanFailure):
                raise batch.error
            features, nb, targets = batch
            lr = learning_rate(config, step)
            for group in optimizer.param_groups:
                group["lr"] = lr
            train_net.train()
            if o.freeze_batchnorm:
                freeze_batchnorm_statistics(train_net)
            for module in keep_frozen:
                module.eval()
            outputs = train_net(features.to(dev), nb.to(dev) if dev.type != "cpu" else nb)
            losses = compute_losses(outputs, targets if dev.type == "cpu" else [_targets_to(t, dev) for t in targets], config.loss)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            if o.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(network.parameters(), o.grad_clip)
            with interrupts_deferred():  # a step is taken whole or not at all, with its count
                optimizer.step()
                state.step = step + 1
            state.seconds = time.perf_counter() - t_start
            since_log += 1
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            terms = {k: float(v.detach()) for k, v in losses.items()}
            if progress and dist.main:
                progress(state.step, o.steps, {**terms, "lr": lr})
            if dist.main and (state.step % config.run.log_every == 0 or state.step == o.steps):
                now = time.perf_counter()
                _append_jsonl(metrics_path, {"kind": "train", "step": state.step, "lr": lr,
                                             **{k: v / since_log for k, v in sums.items()},
                                             "blocks_per_s": round(since_log * o.batch_size / max(now - t_log, 1e-9), 3),
                                             "elapsed_s": round(state.seconds, 1)})
                sums, t_log, since_log = {}, now, 0
            if dist.main and config.validation.every > 0 and state.step % config.validation.every == 0 and state.step < o.steps:
                run_validation()
                checkpoint(last_dir)
                plot_curves(metrics_path, run_dir / "curves.png")
            if dist.world > 1 and config.validation.every > 0 and state.step % config.validation.every == 0:
                torch.distributed.barrier()
        if dist.main:  # inside the try: Ctrl-C during the last validation still saves `last`
            run_validation()
            checkpoint(last_dir)
            plot_curves(metrics_path, run_dir / "curves.png")
    except KeyboardInterrupt as e:
        interrupted = type(e)  # re-raised below (Ctrl-C or SIGTERM's Terminated), once the loader is gone
    except Icm3dError as e:  # a bad scan, say: re-raised below, once the loader is gone
        failure = e.with_traceback(None)  # its traceback (unneeded: one line is shown) holds the loader
    except BaseException:
        _stop_workers(batches)  # else a worker blocked on its queue outlives the process, holding its pipes
        raise
    # Dropping the loader's iterator (its last reference, now that the handled exception and its
    # traceback are cleared) shuts its workers down and releases their queues' semaphores now:
    # the process's exit skips finalisers (cli.app._exit), and the resource tracker would warn.
    del batches
    if failure is not None:
        if dist.main and state.step > 0:  # hours of steps are not lost to a bad file met late
            checkpoint(last_dir)
            log(f"stopped by an error: saved {last_dir} at step {state.step} (fix or remove the file, then --resume)")
        raise failure
    if interrupted:
        if dist.main:
            checkpoint(last_dir)
            log(f"{'terminated' if interrupted is Terminated else 'interrupted'}: saved {last_dir} at step {state.step}")
        raise interrupted()
    if dist.world > 1:
        mine = _param_checksum(network).cpu()
        sums_all = [torch.zeros_like(mine) for _ in range(dist.world)]
        torch.distributed.all_gather(sums_all, mine)
        if dist.main:
            same = all(bool(torch.equal(s, sums_all[0])) for s in sums_all)
            _append_jsonl(metrics_path, {"kind": "ddp", "step": state.step, "ranks": dist.world, "weights_identical": same})
        torch.distributed.destroy_process_group()
    return state


def _worker_init(_: int) -> None:
    """A DataLoader worker: Ctrl-C and SIGTERM are the main process's (it saves ``last``), and the
    worker ends with it. Its exit skips the interpreter's teardown: a worker told to stop while a
    batch it made waits unread in its queue (after a Ctrl-C) otherwise aborts in torch's C++
    teardown ("terminate called without an active exception"), and the main process reports it."""
    import atexit
    import threading

    from icm3d_cli.pipeline.helper_process import follow_main_process

    follow_main_process(ignore_sigterm=True)
    atexit.register(os._exit, 0)  # registered last, so run first: once the loader's loop has returned
    threading.excepthook = lambda args: _quiet_when_main_leaves(args.exc_type, args.exc_value, args.exc_traceback)
    sys.excepthook = _quiet_when_main_leaves  # multiprocessing's fd server thread reports through this one
    torch.set_num_threads(1)


def _quiet_when_main_leaves(exc_type, value, tb) -> None:
    """A worker's threads are multiprocessing's (the queue feeder, the server that hands tensors'
    file descriptors over): a connection the main process dropped by stopping (Ctrl-C, SIGTERM)
    in the middle of a hand-over is no error to print; anything else is."""
    if not issubclass(exc_type, (ConnectionError, EOFError)):
        sys.__excepthook__(exc_type, value, tb)


def _targets_to(t, device: torch.device):
    from dataclasses import replace

    return replace(t, **{k: getattr(t, k).to(device) for k in ("proj", "axis_positive", "flat_cols", "flat_col_targets",
                                                                  "score", "semantic", "instance", "offset")})
