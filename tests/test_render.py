"""Headless preview pictures."""

from __future__ import annotations

import numpy as np

from icm3d_cli.render import GREY, label_colours, palette, render_views


def test_palette_deterministic_and_distinct():
    a, b = palette(50), palette(50)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.shape == (50, 3)
    assert len({tuple(c) for c in a}) == 50


def test_label_colours_by_value():
    labels = np.array([0, 3, -1, 3, 7])
    c = label_colours(labels)
    np.testing.assert_array_equal(c[0], GREY)
    np.testing.assert_array_equal(c[2], GREY)
    np.testing.assert_array_equal(c[1], c[3])
    assert not np.array_equal(c[1], c[4])
    np.testing.assert_array_equal(c[4], palette(8)[7])


def test_render_views_png(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.random((5000, 3)) * [4, 3, 2]
    xyz[:10] = np.nan
    labels = (np.nan_to_num(xyz[:, 0]) // 1).astype(np.int64) + 1
    path = render_views(xyz, label_colours(labels), tmp_path / "p.png", title="t")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert width > height > 300
    assert [p.name for p in tmp_path.iterdir()] == ["p.png"]
