"""Import Open3D without its plotly/dash drawing module until something uses it.

``import open3d`` imports ``open3d.visualization.draw_plotly``, which imports dash and plotly:
about 0.8 s of Open3D's 1.3-1.4 s import on the 2-core development machine (``python -X
importtime -c "import open3d"``), paid by every ``icm3d segment`` run although icm3d never
draws with plotly. :func:`import_open3d` imports Open3D with that one module replaced by a
stand-in whose functions (``get_plotly_fig``, ``draw_plotly``, ``draw_plotly_server``, the
names ``open3d.visualization`` takes from it) and any other attribute load the real module on
first use, so nothing of Open3D is lost. No import hook stays installed afterwards.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import types
from typing import Any

PLOTLY_MODULE = "open3d.visualization.draw_plotly"
PLOTLY_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _load_real() -> types.ModuleType:
    """The real ``draw_plotly`` module, loaded from its file (once)."""
    current = sys.modules.get(PLOTLY_MODULE)
    if current is not None and not isinstance(current, _StandIn):
        return current
    package = sys.modules["open3d.visualization"]
    spec = importlib.machinery.PathFinder.find_spec(PLOTLY_MODULE, package.__path__)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot find {PLOTLY_MODULE}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[PLOTLY_MODULE] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:  # leave the stand-in (or nothing), never a half-run module
        if current is not None:
            sys.modules[PLOTLY_MODULE] = current
        else:
            sys.modules.pop(PLOTLY_MODULE, None)
        raise
    return module


class _StandIn(types.ModuleType):
    """Forwards every attribute to the real module, loading it on first use."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(_load_real(), name)


def _forwarder(name: str):
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(_load_real(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"open3d.visualization.{name} (loads plotly and dash on first use)"
    return call


class _Finder:
    """Meta-path finder that answers only for :data:`PLOTLY_MODULE`, with the stand-in."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        if name != PLOTLY_MODULE:
            return None
        return importlib.machinery.ModuleSpec(name, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        module = _StandIn(spec.name)
        for name in PLOTLY_FUNCTIONS:
            setattr(module, name, _forwarder(name))
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        pass


def import_open3d() -> types.ModuleType:
    """``open3d``, imported without plotly and dash when this process has not imported it yet."""
    if "open3d" in sys.modules:
        return sys.modules["open3d"]
    finder = _Finder()
    sys.meta_path.insert(0, finder)
    try:
        import open3d
    finally:
        sys.meta_path.remove(finder)
    return open3d
