"""Where the shipped ``models/`` and ``configs/`` are: in a checkout they sit beside ``src/``; a
wheel (``pip install .``, not editable) carries them inside the package as ``icm3d_cli/shipped/``
(pyproject.toml maps them there)."""

from __future__ import annotations

from pathlib import Path


def shipped_folder(name: str) -> Path:
    """The shipped folder ``name`` (``models`` or ``configs``): the installed package's copy when
    there is one, else the checkout's (which may not exist, e.g. a package copied without it)."""
    package = Path(__file__).resolve().parent
    installed = package / "shipped" / name
    return installed if installed.is_dir() else package.parents[1] / name
