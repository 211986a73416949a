"""``icm3d synth``: labelled synthetic scans as PLY files, for looking at, training and testing."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import info, report_errors


def synth(
    kind: Annotated[str, typer.Argument(help="Scene kind: indoor (rooms with furniture) or tabletop (clutter on a table).", show_default=False)],
    count: Annotated[int, typer.Option("-n", "--count", help="Number of scans.")] = 1,
    out_dir: Annotated[Path, typer.Option("-o", "--out-dir", help="Output folder.")] = Path("synth"),
    seed: Annotated[int, typer.Option("--seed", help="Seed: the same seed and index always give the same scan.")] = 0,
    start: Annotated[int, typer.Option("--start", help="Index of the first scan (to extend a set).")] = 0,
    points: Annotated[int | None, typer.Option("--points", help="Points per scan (default: the sensor's).")] = None,
    ascii: Annotated[bool, typer.Option("--ascii", help="Write ASCII PLY.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing files.")] = False,
    settings: Annotated[str, typer.Option("--settings", help="Generator settings KEY=VALUE,... as in a synthetic dataset spec (indoor: furniture_per_m2, matched_colours, partial_height, clutter).")] = "",
) -> None:
    """Write labelled synthetic scans: OUT/KIND-sSEED-INDEX.ply and OUT/classes.txt.

    Each PLY holds x, y, z, red, green, blue and the ground-truth labels instance (int32, 0 = none)
    and semantic (int32, index into classes.txt, -1 for the objects of no class that
    `--settings clutter=C` adds), as `icm3d train --data folder:OUT` and `icm3d evaluate --gt`
    read them.
    """
    with report_errors():
        from icm3d_cli.data.datasets import synthetic_settings
        from icm3d_cli.data.synthetic import KINDS, generate_scans
        from icm3d_cli.errors import UsageError
        from icm3d_cli.io import write_scan
        from icm3d_cli.io.atomic import write_bytes_atomic

        if kind not in KINDS:
            raise UsageError(f"unknown scene kind {kind!r} (choose {', '.join(KINDS)})")
        if count < 1 or start < 0:
            raise UsageError("--count must be at least 1 and --start at least 0")
        if points is not None and points < 1:
            raise UsageError(f"--points must be at least 1, got {points}")
        options = synthetic_settings(kind, settings, f"--settings {settings!r}")
        if points is not None:
            if "num_points" in options:
                raise UsageError("give the number of points once: --points or num_points in --settings")
            options["num_points"] = points
        from icm3d_cli.io.atomic import check_out_dir

        check_out_dir(out_dir)
        class_names: list[str] | None = None
        for offset, scan in enumerate(generate_scans(kind, count, seed=seed, start=start, **options)):
            path = out_dir / f"{kind}-s{seed}-{start + offset:04d}.ply"
            write_scan(path, scan, overwrite=overwrite, ascii=ascii)
            class_names = scan.class_names
            n_inst = len(set(scan.instance.tolist()) - {0}) if scan.instance is not None else 0
            info(f"wrote {path} ({scan.num_points:,} points, {n_inst} instances)")
        if class_names:
            classes = out_dir / "classes.txt"
            text = "\n".join(class_names) + "\n"
            if not classes.exists() or classes.read_text(encoding="utf-8") != text:
                write_bytes_atomic(classes, text.encode(), overwrite=True)
