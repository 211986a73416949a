"""Blocks: the tiler covers every point exactly as documented; the sampler makes valid training blocks."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.data.blocks import NO_AUGMENT, AugmentConfig, BlockConfig, BlockSampler, tile
from icm3d_cli.scan import Scan


def _room(n: int, size=(3.3, 2.7, 2.5), seed: int = 0, rgb: bool = True) -> Scan:
    rng = np.random.default_rng(seed)
    xyz = (rng.uniform(0, 1, (n, 3)) * size + (100.0, -50.0, 3.0)).astype(np.float32)
    colours = rng.integers(0, 256, (n, 3)).astype(np.uint8) if rgb else None
    inst = rng.integers(1, 9, n).astype(np.int32)
    return Scan(xyz=xyz, rgb=colours, semantic=(inst % 4).astype(np.int32), instance=inst)


def _expected_windows(local_xy: np.ndarray, tiling, config: BlockConfig) -> np.ndarray:
    """Brute force, independent of the tiler: per point, how many windows of the tiler's grid hold it."""
    lo = local_xy.min(axis=0)
    starts = tiling.centres[:, :2] - config.block_size / 2
    nx = int(round((starts[:, 0].max() - lo[0]) / config.stride)) + 1
    ny = int(round((starts[:, 1].max() - lo[1]) / config.stride)) + 1
    per_axis = []
    for axis, count in ((0, nx), (1, ny)):
        c = np.zeros(len(local_xy), np.int64)
        for i in range(count):
            s = lo[axis] + i * config.stride
            c += (local_xy[:, axis] >= s - 1e-6) & (local_xy[:, axis] < s + config.block_size - 1e-6)
        per_axis.append(c)
    return per_axis[0] * per_axis[1]


def _check_tiling(scan: Scan, config: BlockConfig, seed: int = 0):
    tiling = tile(scan, config, seed)
    n = config.num_points
    valid = tiling.valid_mask()
    assert tiling.indices.shape == (len(tiling), n) and tiling.indices.dtype == np.int64
    assert (tiling.num_valid >= 1).all() and (tiling.num_valid <= n).all()
    # padding rows repeat the sample's own rows cyclically
    cols = np.arange(n)[None, :] % tiling.num_valid[:, None]
    np.testing.assert_array_equal(tiling.indices, np.take_along_axis(tiling.indices, cols, axis=1))
    # each point: once per window that holds it, never twice in one window
    pairs = tiling.window[:, None] * scan.num_points + tiling.indices
    flat = pairs[valid]
    assert len(np.unique(flat)) == len(flat)
    counts = np.bincount(tiling.indices[valid], minlength=scan.num_points)
    local = scan.local_xyz().astype(np.float64)
    np.testing.assert_array_equal(counts, _expected_windows(local[:, :2], tiling, config))
    assert counts.min() >= 1
    return tiling


@pytest.mark.parametrize("n", [3000, 30_000, 200_000])
def test_tiling_covers_every_point_once_per_window(n):
    _check_tiling(_room(n), BlockConfig(num_points=1024))


def test_dense_windows_are_split_and_small_scans_are_one_window():
    dense = _room(20_000, size=(0.9, 0.8, 1.0))
    tiling = _check_tiling(dense, BlockConfig(num_points=4096))
    assert len(np.unique(tiling.window)) == 1 and len(tiling) == 5
    assert tiling.num_valid.sum() == 20_000 and tiling.num_valid.max() - tiling.num_valid.min() <= 1


def test_tiling_with_stride_not_dividing_the_block():
    _check_tiling(_room(5000, size=(4.1, 1.7, 2.0)), BlockConfig(block_size=1.0, stride=0.3, num_points=512))


def test_block_coordinates_and_features():
    scan = _room(8000)
    config = BlockConfig(num_points=1024)
    tiling = tile(scan, config)
    xyz, feats = tiling.batch(0, len(tiling))
    assert xyz.dtype == np.float32 and feats.shape == (len(tiling), 1024, 9)
    assert np.abs(xyz[..., :2]).max() <= 0.5 + 1e-5
    np.testing.assert_array_equal(feats[..., :3], xyz)
    np.testing.assert_allclose(feats[..., 3:6], scan.rgb[tiling.indices] / 255.0, atol=1e-6)
    assert feats[..., 6:].min() >= 0 and feats[..., 6:].max() <= 1 + 1e-6
    b = tiling.block(3)
    np.testing.assert_array_equal(b.instance, scan.instance[tiling.indices[3]])
    # samples of one window share the window's centre; z centre: middle of the window's height range
    z_span = [np.ptp(xyz[i, : tiling.num_valid[i], 2]) for i in range(len(tiling))]
    assert max(z_span) <= 2.5 + 1e-4


def test_features_without_colour_and_config_options():
    scan = _room(2000, rgb=False)
    tiling = tile(scan, BlockConfig(num_points=256))
    _, feats = tiling.batch(0, 2)
    assert (feats[..., 3:6] == 0.5).all()
    floor = tile(scan, BlockConfig(num_points=256, use_rgb=False, use_normalized_xyz=False, z_centre="floor"))
    xyz, feats = floor.batch(0, 1)
    assert feats.shape[-1] == 3 and xyz[..., 2].min() >= 0


def test_tiling_is_deterministic():
    scan = _room(12_000)
    a, b, c = tile(scan, BlockConfig(num_points=2048), 0), tile(scan, BlockConfig(num_points=2048), 0), tile(scan, BlockConfig(num_points=2048), 1)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.centres, b.centres)
    assert not np.array_equal(a.indices, c.indices)


def test_non_finite_points_are_reported_not_tiled():
    scan = _room(3000)
    scan.xyz[[5, 17]] = np.nan
    tiling = tile(scan, BlockConfig(num_points=512))
    np.testing.assert_array_equal(tiling.uncovered, [5, 17])
    counts = np.bincount(tiling.indices[tiling.valid_mask()], minlength=3000)
    assert counts[5] == counts[17] == 0 and (np.delete(counts, [5, 17]) >= 1).all()


@pytest.mark.slow
def test_tiling_two_million_points():
    scan = _room(2_000_000, size=(30.0, 20.0, 3.0))
    _check_tiling(scan, BlockConfig())


def test_config_round_trip_and_validation():
    config = BlockConfig(block_size=1.5, stride=0.75, num_points=2048, use_rgb=False)
    assert BlockConfig.from_dict(config.to_dict()) == config
    assert config.feature_names == ("x", "y", "z", "x_norm", "y_norm", "z_norm")
    aug = AugmentConfig(scale=(0.8, 1.2))
    assert AugmentConfig.from_dict(aug.to_dict()) == aug
    with pytest.raises(ValueError, match="stride"):
        BlockConfig(stride=2.0)
    with pytest.raises(ValueError, match="unknown"):
        BlockConfig.from_dict({"block_size": 1.0, "colour": True})


def test_sampler_blocks():
    scan = _room(20_000)
    config = BlockConfig(num_points=2048)
    plain = BlockSampler(scan, config, NO_AUGMENT)
    b = plain.sample(np.random.default_rng(0))
    assert b.xyz.shape == (2048, 3) and b.features.shape == (2048, 9) and b.features.dtype == np.float32
    assert np.abs(b.xyz[:, :2]).max() <= 0.5 + 1e-5
    local = scan.local_xyz()[b.indices].astype(np.float64) - b.centre
    np.testing.assert_allclose(b.xyz, local, atol=1e-5)
    np.testing.assert_array_equal(b.semantic, scan.semantic[b.indices])
    assert len(np.unique(b.indices)) == 2048 == b.num_valid
    aug = BlockSampler(scan, config, AugmentConfig())
    r1, r2 = aug.sample(np.random.default_rng(3)), aug.sample(np.random.default_rng(3))
    np.testing.assert_array_equal(r1.features, r2.features)
    assert np.abs(r1.xyz[:, :2]).max() <= 0.5 * np.sqrt(2) * 1.1 + 1e-5
    # distances inside a block are preserved up to the scale jitter
    d_aug = np.linalg.norm(r1.xyz[0] - r1.xyz[1:], axis=1)
    d_raw = np.linalg.norm(scan.local_xyz()[r1.indices[0]] - scan.local_xyz()[r1.indices[1:]], axis=1)
    ratio = d_aug[d_raw > 0.01] / d_raw[d_raw > 0.01]
    assert 0.9 - 1e-4 <= ratio.min() and ratio.max() <= 1.1 + 1e-4 and np.ptp(ratio) < 1e-3


def test_sampler_pads_sparse_scans():
    scan = _room(300)
    b = BlockSampler(scan, BlockConfig(num_points=1024), NO_AUGMENT).sample(np.random.default_rng(0))
    assert b.indices.shape == (1024,) and b.num_valid <= 300
    assert len(np.unique(b.indices)) == b.num_valid


def test_sampler_thins_columns_to_the_drawn_voxel():
    """``voxel=(v, v)``: no two rows of a block share a v-cube of the drawn grid, so a dense
    column keeps at most one point per cube it reaches, and a range draws varied densities."""
    from dataclasses import replace

    scan = _room(200_000)
    config = BlockConfig(num_points=2048)
    rng = np.random.default_rng(0)
    dense = BlockSampler(scan, config, NO_AUGMENT).sample(rng)
    assert dense.num_valid == 2048
    thin = BlockSampler(scan, config, replace(NO_AUGMENT, voxel=(0.1, 0.1)))
    for _ in range(5):
        b = thin.sample(rng)
        pts = scan.local_xyz()[b.indices[: b.num_valid]].astype(np.float64)
        assert len(np.unique(b.indices)) == b.num_valid
        extent = np.ptp(pts, axis=0)
        assert b.num_valid <= np.prod(np.floor(extent / 0.1) + 2)  # cubes of 0.1 m the column can reach
        # a box of side v around a point meets at most 8 cubes of any v-grid: at most 7 others in it
        d = np.abs(pts[:, None, :] - pts[None, :, :]).max(axis=-1)
        np.fill_diagonal(d, 1.0)
        close = (d < 0.05).sum(axis=1)
        assert close.max() <= 7
    sizes = [BlockSampler(scan, config, replace(NO_AUGMENT, voxel=(0.1, 0.3))).sample(np.random.default_rng(s)).num_valid
             for s in range(6)]
    assert max(sizes) < 2048 and len(set(sizes)) > 1
    aug = AugmentConfig(voxel=(0.03, 0.08))
    assert AugmentConfig.from_dict(aug.to_dict()) == aug
    with pytest.raises(ValueError, match="voxel"):
        AugmentConfig(voxel=(0.08, 0.03))


def test_colour_field_replaces_a_blocks_colours_with_a_smooth_field_unrelated_to_objects():
    """``colour_field=1``: every block's rgb features are the random field (smooth: near points
    get near colours; the same seed gives the same field); ``0`` draws nothing, so existing runs
    sample exactly the blocks they did; scans without colours keep the no-colour value."""
    from dataclasses import replace

    from icm3d_cli.data.blocks import NO_COLOUR, random_colour_field

    scan = _room(20_000)
    config = BlockConfig(num_points=1024)
    field = BlockSampler(scan, config, replace(NO_AUGMENT, colour_field=1.0))
    b = field.sample(np.random.default_rng(5))
    rgb = b.features[:, 3:6]
    assert rgb.min() >= 0 and rgb.max() <= 1
    own = scan.rgb[b.indices].astype(np.float32) / 255
    assert np.abs(rgb - own).mean() > 0.1  # not the scan's colours
    pts = scan.local_xyz()[b.indices].astype(np.float64)
    near = np.linalg.norm(pts[:, None] - pts[None], axis=-1) < 0.02
    i, j = np.nonzero(np.triu(near, 1))
    assert np.abs(rgb[i] - rgb[j]).max() < 0.25  # smooth: a 2 cm step changes a channel by < 2 pi 0.02 / 0.3 / 2
    np.testing.assert_array_equal(field.sample(np.random.default_rng(5)).features, b.features)
    g = np.random.default_rng(1)
    np.testing.assert_allclose(random_colour_field(pts, g)[:1], random_colour_field(pts[:1], np.random.default_rng(1)))
    off, on = BlockSampler(scan, config, NO_AUGMENT), BlockSampler(scan, config, replace(NO_AUGMENT, colour_field=0.0))
    np.testing.assert_array_equal(off.sample(np.random.default_rng(2)).features, on.sample(np.random.default_rng(2)).features)
    grey = BlockSampler(_room(5_000, rgb=False), config, replace(NO_AUGMENT, colour_field=1.0)).sample(np.random.default_rng(0))
    assert np.all(grey.features[:, 3:6] == NO_COLOUR)
    with pytest.raises(ValueError, match="colour_field"):
        AugmentConfig(colour_field=1.5)


def test_grid_coordinates_are_the_frame_the_cube_grid_divides():
    """``x_grid``: each block's own bounds mapped to [-1, 1]; quantised to ``Ns`` steps it gives the
    cube index of ``model.grid`` (checked against a naive float64 reference)."""
    from icm3d_cli.data.blocks import grid_coordinates
    from icm3d_cli.model.grid import cube_grid, cube_index

    rng = np.random.default_rng(0)
    local = (rng.uniform(-0.5, 0.5, (3, 500, 3)) * (1.0, 1.0, 2.5)).astype(np.float32)
    g = grid_coordinates(local)
    assert g.shape == local.shape and g.dtype == np.float32
    ref = np.stack([2 * (b - b.min(0)) / (b.max(0) - b.min(0)) - 1 for b in local.astype(np.float64)])
    np.testing.assert_allclose(g, ref, atol=1e-6)
    assert (g.min(axis=1) == -1).all() and np.allclose(g.max(axis=1), 1)
    ns = 20
    for b in range(3):
        lo, size = cube_grid(local[b], ns)
        from_grid = np.clip(np.floor((g[b].astype(np.float64) + 1) / 2 * ns), 0, ns - 1)
        agree = (from_grid == cube_index(local[b], lo, size, ns)).mean()
        assert agree > 0.995  # only points on a cube boundary may round the other way
    flat = grid_coordinates(np.zeros((1, 10, 3), np.float32))
    assert (flat == -1).all()  # a block without extent along an axis: -1, not a division by zero


def test_grid_features_in_training_and_inference_blocks():
    scan = _room(20_000)
    config = BlockConfig(num_points=1024, use_grid_xyz=True)
    assert config.feature_names[-3:] == ("x_grid", "y_grid", "z_grid") and config.num_features == 12
    from icm3d_cli.data.blocks import grid_coordinates

    b = BlockSampler(scan, config, AugmentConfig()).sample(np.random.default_rng(1))
    np.testing.assert_array_equal(b.features[:, 9:], grid_coordinates(b.xyz))
    tiling = tile(_room(600), config)  # sparse: padded rows repeat, so the bounds are the same
    xyz, feats = tiling.batch(0, 1)
    distinct = int(tiling.num_valid[0])
    assert distinct < 1024
    _, trimmed = tiling.batch(0, 1, distinct)
    np.testing.assert_array_equal(trimmed[0], feats[0, :distinct])
    np.testing.assert_array_equal(feats[0, :, 9:], grid_coordinates(xyz[0]))


def test_brightness_and_white_balance_scale_a_blocks_colours_by_one_gain_per_channel():
    """Every point of a block gets the same per-channel gain, within the configured ranges; the
    defaults draw nothing (existing runs sample the same blocks); bad ranges are refused."""
    from dataclasses import replace

    scan = _room(20_000)
    config = BlockConfig(num_points=1024)
    dim = BlockSampler(scan, config, replace(NO_AUGMENT, brightness=(0.5, 0.6), white_balance=0.1))
    for seed in range(4):
        b = dim.sample(np.random.default_rng(seed))
        own = scan.rgb[b.indices].astype(np.float32) / 255
        bright = own.min(axis=1) > 0.05
        gain = b.features[bright, 3:6] / own[bright]
        np.testing.assert_allclose(gain, np.broadcast_to(gain[0], gain.shape), rtol=1e-4)  # one gain per channel
        assert np.all(gain[0] >= 0.5 * 0.9 - 1e-6) and np.all(gain[0] <= 0.6 * 1.1 + 1e-6)
    off = BlockSampler(scan, config, NO_AUGMENT)
    same = BlockSampler(scan, config, replace(NO_AUGMENT, brightness=(1.0, 1.0), white_balance=0.0))
    np.testing.assert_array_equal(off.sample(np.random.default_rng(2)).features, same.sample(np.random.default_rng(2)).features)
    aug = AugmentConfig(brightness=(0.5, 1.1), white_balance=0.1)
    assert AugmentConfig.from_dict(aug.to_dict()) == aug
    with pytest.raises(ValueError, match="brightness"):
        AugmentConfig(brightness=(1.1, 0.5))
    with pytest.raises(ValueError, match="white_balance"):
        AugmentConfig(white_balance=1.0)


def test_shading_scales_colours_by_a_smooth_positive_field_and_is_off_by_default():
    """``shading=S``: each point's colour times one gain for its three channels, the gain smooth
    over space (near points, near gains) and spread like ``exp(S * N(0, 1))``; 0 draws nothing;
    out-of-range spreads are refused."""
    from dataclasses import replace

    from icm3d_cli.data.blocks import random_shading

    scan = _room(20_000)
    config = BlockConfig(num_points=1024)
    lit = BlockSampler(scan, config, replace(NO_AUGMENT, shading=0.5))
    b = lit.sample(np.random.default_rng(3))
    own = scan.rgb[b.indices].astype(np.float32) / 255
    ok = (own.min(axis=1) > 0.05) & (b.features[:, 3:6].max(axis=1) < 0.999)  # unclipped rows
    gain = b.features[ok, 3:6] / own[ok]
    np.testing.assert_allclose(gain, np.repeat(gain[:, :1], 3, axis=1), rtol=1e-4)  # one gain per point
    assert gain.min() > 0 and gain[:, 0].std() > 0.05  # it varies within the block
    pts = scan.local_xyz()[b.indices].astype(np.float64)
    g = random_shading(pts, 0.5, np.random.default_rng(0))[:, 0]
    near = np.linalg.norm(pts[:, None] - pts[None], axis=-1) < 0.02
    i, j = np.nonzero(np.triu(near, 1))
    assert np.abs(np.log(g[i]) - np.log(g[j])).max() < 0.5 * 2 * np.pi * 0.02 / 0.5 * 4 / np.sqrt(2) + 1e-6  # Lipschitz bound
    spread = np.log(random_shading(np.random.default_rng(1).uniform(-50, 50, (20_000, 3)), 0.5, np.random.default_rng(2)))
    assert 0.4 < spread.std() < 0.6
    off, zero = BlockSampler(scan, config, NO_AUGMENT), BlockSampler(scan, config, replace(NO_AUGMENT, shading=0.0))
    np.testing.assert_array_equal(off.sample(np.random.default_rng(2)).features, zero.sample(np.random.default_rng(2)).features)
    aug = AugmentConfig(shading=0.4)
    assert AugmentConfig.from_dict(aug.to_dict()) == aug
    with pytest.raises(ValueError, match="shading"):
        AugmentConfig(shading=-0.1)


def test_a_wide_tiling_holds_its_samples_rows_lazily():
    """The samples' (S, N) point indices are drawn on demand, slice by slice, equal to the whole
    array; the tiling itself holds a few arrays of one entry per (point, window) pair or sample,
    not S x N (1.6 GB for a 120 m x 100 m tile)."""
    scan = _room(20_000, size=(12.0, 10.0, 0.2), seed=4)
    tiling = tile(scan, BlockConfig())  # 4096 rows a sample, a few hundred points a window
    whole = tiling.indices
    assert whole.shape == (len(tiling), 4096) and len(tiling) > 400
    for start, stop, rows in ((0, 1, None), (5, 9, 100), (len(tiling) - 3, len(tiling), 4096)):
        assert np.array_equal(tiling.rows(start, stop, rows), whole[start:stop, :rows])
    held = sum(a.nbytes for a in (tiling.order, tiling.base, tiling.step, tiling.num_valid, tiling.window, tiling.centres))
    assert held < whole.nbytes / 10
