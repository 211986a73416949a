"""The wheel: every package of src/ is listed in pyproject.toml, and a non-editable install carries
the shipped models and configs, found from any folder."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _setuptools() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]


def test_every_package_of_src_is_listed_and_the_shipped_folders_are_mapped():
    config = _setuptools()
    found = {str(p.parent.relative_to(REPO / "src")).replace(os.sep, ".") for p in (REPO / "src").rglob("__init__.py")}
    listed = set(config["packages"])
    assert found - listed == set(), "packages missing from pyproject.toml's list"
    shipped = {name: folder for name, folder in config["package-dir"].items() if name}
    assert shipped == {"icm3d_cli.shipped.models": "models", "icm3d_cli.shipped.configs": "configs"}
    assert listed - found == set(shipped)
    assert (REPO / "models" / "indoor-synthetic" / "model.safetensors").is_file()


@pytest.mark.slow
def test_a_wheel_carries_the_shipped_models_and_configs(tmp_path):
    pytest.importorskip("setuptools", reason="building the wheel without network needs setuptools (the test extra)")
    source = tmp_path / "source"  # built from a copy: setuptools writes build/ beside the sources
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    for name in ("src", "models", "configs"):
        shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(tmp_path / "dist"), str(source)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("icm3d-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in (REPO / "models").iterdir():
        for f in model.iterdir():
            assert f"icm3d_cli/shipped/models/{model.name}/{f.name}" in names
    for f in (REPO / "configs").glob("*.toml"):
        assert f"icm3d_cli/shipped/configs/{f.name}" in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)  # a pure-Python wheel installs as its files
    probe = ("import icm3d_cli\n"
             "from icm3d_cli.pipeline.models import resolve_model, open_model, shipped_model_names\n"
             "from icm3d_cli.config import config_path\n"
             "print(icm3d_cli.__file__); print(resolve_model('indoor-synthetic')); print(config_path('tiny-test'))\n"
             "print(','.join(shipped_model_names())); open_model('indoor-synthetic')\n")
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("ICM3D_MODELS", None)
    run = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    package, model, config, names = run.stdout.split()
    assert Path(package).is_relative_to(site) and Path(model).is_relative_to(site) and Path(config).is_relative_to(site)
    assert names.split(",")[0] == "indoor-synthetic" and "scannet-dev" in names.split(",")
