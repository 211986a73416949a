"""Open3D without plotly and dash until they are used (a fresh interpreter per check)."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_open3d_imports_without_dash_and_no_hook_stays():
    out = _run("""
        import sys
        from icm3d_cli.open3d_import import import_open3d, _Finder
        o3d = import_open3d()
        assert o3d.geometry.PointCloud is not None and o3d.visualization.draw_geometries is not None
        print("dash" in sys.modules, "plotly" in sys.modules, any(isinstance(f, _Finder) for f in sys.meta_path))
    """)
    assert out == "False False False"


def test_the_plotly_functions_still_work_and_load_the_real_module():
    out = _run("""
        import sys
        import numpy as np
        from icm3d_cli.open3d_import import import_open3d
        o3d = import_open3d()
        stand_in = sys.modules["open3d.visualization.draw_plotly"]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((20, 3))))
        fig = o3d.visualization.get_plotly_fig([cloud])
        real = sys.modules["open3d.visualization.draw_plotly"]
        print(type(fig).__name__, "dash" in sys.modules, real.get_plotly_fig.__module__,
              stand_in.go is real.go, stand_in is not real)
    """)
    assert out == "Figure True open3d.visualization.draw_plotly True True"


def test_an_open3d_imported_first_is_returned_as_it_is():
    out = _run("""
        import sys
        import open3d
        from icm3d_cli.open3d_import import import_open3d
        print(import_open3d() is open3d, "dash" in sys.modules)
    """)
    assert out == "True True"
