"""``icm3d export``: labelled clouds to other tools' formats, or a model to ONNX/TorchScript."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import error_line, info, report_errors


def _export_clouds(inputs: list[str], to: str, out_dir: Path | None, overwrite: bool, label_map: Path | None,
                   classes: Path | None, fields: str | None, color_by: str) -> None:
    from icm3d_cli.errors import UsageError
    from icm3d_cli.export.clouds import (expand_labelled, export_cloud, load_labelled, parse_label_map, read_class_list,
                                         warn_unknown_label_map_keys)
    from icm3d_cli.io.atomic import check_out_dir

    if out_dir is not None:
        with report_errors():
            check_out_dir(out_dir)
    mapping = parse_label_map(label_map) if label_map else None
    names = read_class_list(classes) if classes else None
    paths = expand_labelled(inputs)
    failures, last_code = 0, 0
    warned: set[tuple[str, ...]] = set()  # --label-map keys naming no class: said once a run
    for path in paths:
        try:
            with report_errors():
                cloud = load_labelled(path, names, fields)
                warn_unknown_label_map_keys(mapping, cloud.class_names, warned)
                try:
                    written = export_cloud(cloud, to, out_dir or path.parent, overwrite, mapping, color_by)
                except OSError as e:  # e.g. no permission beside the input (the file: a temporary name)
                    folder = Path(e.filename).parent if e.filename else out_dir or path.parent
                    raise UsageError(f"cannot write in {folder} ({e.strerror or e})", path) from None
                info(f"wrote {written.path} ({written.instances} instances)")
        except typer.Exit as e:
            failures, last_code = failures + 1, e.exit_code
    if failures:
        if failures < len(paths):
            error_line(f"{failures} of {len(paths)} files could not be exported")
            raise typer.Exit(1)
        raise typer.Exit(last_code)


def export(
    inputs: Annotated[list[str] | None, typer.Argument(help="Labelled clouds (segment's X.icm3d.ply, or any file with instance labels), or folders of segment's outputs (their *.icm3d.ply files).", show_default=False)] = None,
    to: Annotated[str, typer.Option("--to", help="instances, scannet, s3dis, las, laz, pcd, npz, csv, colored-ply; with --model: onnx or torchscript.")] = "",
    out: Annotated[Path | None, typer.Option("-o", "--out", help="Output folder for clouds (default: beside each input); the output file for --model.")] = None,
    model: Annotated[str | None, typer.Option("--model", "-m", help="Export this model's network instead of clouds.")] = None,
    label_map: Annotated[Path | None, typer.Option("--label-map", help="Class name (or index) -> label id: JSON object or 'NAME ID' lines (scannet ids, s3dis names, las codes); classes it does not name keep their defaults.")] = None,
    classes: Annotated[Path | None, typer.Option("--classes", help="Class names, one per line (default: the X.icm3d.json beside the input).")] = None,
    fields: Annotated[str | None, typer.Option("--fields", help="Label fields of the inputs: instance=NAME,semantic=NAME.")] = None,
    color_by: Annotated[str, typer.Option("--color-by", help="colored-ply: colour by instance or semantic.")] = "instance",
    tolerance: Annotated[float, typer.Option("--tolerance", help="--model: largest allowed difference from the eager network on the check block.")] = 1e-4,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace outputs that exist.")] = False,
) -> None:
    """Export labelled clouds for the next tool, or a model's network to ONNX/TorchScript.

    Clouds: `icm3d export LABELLED... --to FORMAT [-o OUT_DIR]`

    Network: `icm3d export --model MODEL --to onnx|torchscript -o FILE`

    The network export takes the features and the neighbourhood index tensors as inputs (compute
    them with icm3d_cli.model.neighbours) and checks itself against the eager model on a sample
    block: it fails when any output differs by more than --tolerance.
    """
    with report_errors():
        from icm3d_cli.errors import UsageError

        to = to.lower()
        if model is not None:
            if inputs:
                raise UsageError("give either labelled clouds or --model, not both")
            if to not in ("onnx", "torchscript"):
                raise UsageError("--model exports to --to onnx or --to torchscript")
            if out is None:
                raise UsageError("--model needs -o FILE")
            from icm3d_cli import api
            from icm3d_cli.cli.console import configure_torch

            configure_torch()
            loaded = api.load_model(model, "cpu", "fp32")
            report = api.export_network(loaded, to, out, tolerance=tolerance, overwrite=overwrite)
            info(f"wrote {out} ({to}; max difference from the eager network {report['max_abs_diff']:.2e}, "
                 f"tolerance {tolerance:g})")
            return
        if not inputs:
            raise UsageError("give labelled clouds to export (or --model MODEL --to onnx|torchscript -o FILE)")
        from icm3d_cli.export.clouds import FORMATS

        if to in ("onnx", "torchscript"):
            raise UsageError(f"--to {to} exports a network: use --model MODEL")
        if not to:
            raise UsageError(f"--to FORMAT is required ({', '.join(FORMATS)})")
        if to not in FORMATS:
            raise UsageError(f"--to must be one of {', '.join(FORMATS)}, onnx, torchscript (got {to!r})")
        if color_by not in ("instance", "semantic"):
            raise UsageError(f"--color-by must be instance or semantic, got {color_by!r}")
        _export_clouds(inputs, to, out, overwrite, label_map, classes, fields, color_by)
