"""``icm3d train``: labelled scans in, a model folder out."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import info, report_errors, settings, stderr, warn


def train(
    data: Annotated[str | None, typer.Option("--data", help="Training data: synthetic:indoor[:N[:furniture_per_m2=F,matched_colours=P,partial_height=P,clutter=C,num_points=K]], synthetic:tabletop[:N], scannet:PATH, s3dis:PATH, folder:PATH (overrides data.train).")] = None,
    out: Annotated[Path, typer.Option("-o", "--out", help="Run folder: config.toml, metrics.jsonl, curves.png, checkpoints/{last,best}.")] = Path("runs/train"),
    val: Annotated[str | None, typer.Option("--val", help="Validation data spec (default: rooms held out of --data).")] = None,
    mix: Annotated[str | None, typer.Option("--mix", help="A second training data spec mixed in (data.mix; data.mix_share of the blocks, default half), its classes moved onto those of --data.")] = None,
    config: Annotated[str | None, typer.Option("-c", "--config", help="TOML config: a file, or a shipped config by name (tiny-test, indoor-synthetic, ... in configs/); --set and the options here override it.")] = None,
    overrides: Annotated[list[str] | None, typer.Option("--set", help="Override any config key: --set optim.lr=3e-4 (repeatable).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out from checkpoints/last.")] = False,
    steps: Annotated[int | None, typer.Option("--steps", help="Total optimisation steps (optim.steps).")] = None,
    epochs: Annotated[int | None, typer.Option("--epochs", help="Total steps as epochs: one epoch = one block per training scan.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of weights, block sampling and splits (run.seed).")] = None,
    init: Annotated[str | None, typer.Option("--init", help="Start from the weights of this model folder or shipped model (run.init_from); classes are matched by name.")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="DataLoader worker processes (run.workers; 0 = in the main process).")] = None,
) -> None:
    """Train an ICM-3D model on labelled scans.

    The resolved config is saved in the run and inside every model folder. Ctrl-C saves
    checkpoints/last and exits with 130 (SIGTERM, a cluster's time limit: the same, with 143);
    --resume continues from it and ends where an uninterrupted run would. Runs under torchrun for data-parallel training (rank 0 writes).
    """
    with report_errors():
        import signal

        # A run started in the background (nohup ... &) inherits an ignored SIGINT; restore the
        # default so `kill -INT` saves checkpoints/last like Ctrl-C does.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from icm3d_cli.cli.console import configure_torch
        from icm3d_cli.config import resolve_config
        from icm3d_cli.errors import UsageError

        sets = list(overrides or [])
        if data:
            sets.append(f"data.train={json.dumps(data)}")  # a TOML basic string (quotes, backslashes)
        if val:
            sets.append(f"data.val={json.dumps(val)}")
        if mix:
            sets.append(f"data.mix={json.dumps(mix)}")
        if steps is not None and epochs is not None:
            raise UsageError("give --steps or --epochs, not both")
        if steps is not None:
            sets.append(f"optim.steps={steps}")
        if seed is not None:
            sets.append(f"run.seed={seed}")
        if init is not None:
            sets.append(f"run.init_from={json.dumps(init)}")
        if workers is not None:
            sets.append(f"run.workers={workers}")
        if resume:
            from icm3d_cli.pipeline.checkpoints import resume_config

            config, set_aside = resume_config(out, config)
            if set_aside:
                warn(f"--resume continues {out} with its own config.toml: -c {set_aside} is not read "
                     "(change single keys with --set)")
        cfg = resolve_config(config, sets)
        if epochs is not None:
            from icm3d_cli.data.datasets import open_dataset

            scans = len(open_dataset(cfg.data.train, seed=cfg.data.synthetic_seed))
            cfg = resolve_config(config, [*sets, f"optim.steps={max(1, epochs * scans // cfg.optim.batch_size)}"])
        configure_torch()
        from icm3d_cli.pipeline.train import train as run_training

        command = "icm3d " + " ".join(sys.argv[1:]) if "train" in sys.argv[1:] else ""  # as typed, global options too
        state = _with_progress(lambda progress: run_training(cfg, out, resume=resume, device=settings.device,
                                                             progress=progress, log=info, command=command),
                               cfg.optim.steps, cfg.run.log_every)
        best = f"; best {cfg.validation.best_metric} {state.best:.3f} at step {state.best_step}" if state.best is not None else ""
        took = f"{state.seconds / 60:.1f} min" if state.seconds >= 60 else f"{state.seconds:.0f} s"
        info(f"done: {state.step} steps in {took}{best}; model folders in {out / 'checkpoints'}")


def _loss_text(terms: dict[str, float]) -> str:
    return " ".join(f"{k} {v:.3f}" for k, v in terms.items() if k != "lr") + f" lr {terms['lr']:.1e}"


def _with_progress(run, total: int, every: int):
    """Run ``run(progress)`` with a Rich progress bar on a terminal; where stderr is a file or a
    pipe (a long run under nohup, a CI log), one plain line every ``every`` steps instead."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    if settings.quiet:
        return run(None)
    if not stderr.is_terminal:
        start, first = time.monotonic(), []

        def plain(step: int, steps: int, terms: dict[str, float]) -> None:
            if not first:  # a resumed run's first step here is not 1
                first.append(step)
            if step % max(every, 1) and step != steps:
                return
            elapsed = time.monotonic() - start
            eta = elapsed / (step - first[0] + 1) * (steps - step)
            info(f"step {step}/{steps} {_loss_text(terms)} elapsed {elapsed / 60:.1f} min eta {eta / 60:.1f} min")

        return run(plain)
    columns = (TextColumn("step {task.completed}/{task.total}"), BarColumn(), TextColumn("{task.fields[terms]}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=stderr, transient=False) as bar:
        task = bar.add_task("train", total=total, terms="")

        def progress(step: int, steps: int, terms: dict[str, float]) -> None:
            bar.update(task, completed=step, terms=_loss_text(terms))

        return run(progress)
