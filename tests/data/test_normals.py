"""Estimated normals (data/normals.py) and the ``use_normals`` block feature."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.data.blocks import AugmentConfig, BlockConfig, BlockSampler, PreparedScan, tile
from icm3d_cli.data.normals import UPWARD, estimate_normals, orient_normals
from icm3d_cli.scan import Scan


def _box_room(spacing: float, size=(4.0, 3.0, 2.5), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on the floor and the four walls of a box room (a jitter of a grid of ``spacing``),
    with the normal each should get: up on the floor, into the room on the walls."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size

    def grid(a: float, b: float) -> np.ndarray:
        u, v = np.meshgrid(np.arange(0, a, spacing), np.arange(0, b, spacing), indexing="ij")
        g = np.c_[u.ravel(), v.ravel()]
        return g + rng.uniform(0, spacing, g.shape)

    parts, normals = [], []
    f = grid(sx, sy)
    parts.append(np.c_[f, np.zeros(len(f))]); normals.append([0, 0, 1])
    for x, n in ((0.0, [1, 0, 0]), (sx, [-1, 0, 0])):
        w = grid(sy, sz)
        parts.append(np.c_[np.full(len(w), x), w]); normals.append(n)
    for y, n in ((0.0, [0, 1, 0]), (sy, [0, -1, 0])):
        w = grid(sx, sz)
        parts.append(np.c_[w[:, 0], np.full(len(w), y), w[:, 1]]); normals.append(n)
    expected = np.concatenate([np.tile(n, (len(p), 1)) for p, n in zip(parts, normals)]).astype(np.float64)
    return np.concatenate(parts), expected


def _away_from_edges(xyz: np.ndarray, size=(4.0, 3.0, 2.5), margin: float = 0.15) -> np.ndarray:
    """Points farther than ``margin`` from every edge of the box (where two planes meet): each
    point lies on one face, so a point near two faces' planes is near an edge."""
    on_faces = sum(((np.abs(xyz[:, a]) < margin) | (np.abs(xyz[:, a] - t) < margin)).astype(int) for a, t in enumerate(size))
    return on_faces <= 1


@pytest.mark.parametrize("spacing", [0.01, 0.04])
def test_plane_normals_point_up_or_into_the_room_at_any_density(spacing):
    xyz, expected = _box_room(spacing)
    normals = estimate_normals(xyz)
    assert normals.dtype == np.float32 and normals.shape == xyz.shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    inside = _away_from_edges(xyz)
    assert inside.mean() > 0.7
    cos = np.einsum("ij,ij->i", normals[inside].astype(np.float64), expected[inside])
    assert cos.min() > 0.99, f"worst plane normal off by {np.degrees(np.arccos(cos.min())):.1f} degrees"


def test_normals_of_a_curved_surface_match_the_analytic_ones_dense_or_thinned():
    """A cylinder (radius 0.4 m, axis vertical, off the scan's centre so orientation is tested on
    both sides): dense and 4 cm scans get the same normals, the radial direction up to the rule."""
    rng = np.random.default_rng(3)
    for n in (60_000, 4_000):
        t, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 1.5, n)
        radial = np.c_[np.cos(t), np.sin(t), np.zeros(n)]
        xyz = radial * 0.4 + [2.0, 1.0, 0.0]
        xyz[:, 2] = z
        room = np.c_[rng.uniform(0, 5, 3000), rng.uniform(0, 3, 3000), np.zeros(3000)]  # a floor sets the centre
        normals = estimate_normals(np.r_[xyz, room])[:n].astype(np.float64)
        want = orient_normals(radial, xyz, np.array([2.5, 1.5, 0.75]))
        mid = (z > 0.15) & (z < 1.35)  # away from the floor and the cut top
        cos = np.einsum("ij,ij->i", normals[mid], want[mid])
        assert np.median(cos) > 0.995 and np.quantile(cos, 0.02) > 0.95


def test_orientation_rule_against_a_naive_loop():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    xyz, centre = rng.uniform(0, 4, (500, 3)), np.array([2.0, 2.0, 1.0])
    got = orient_normals(n, xyz, centre)
    for i in range(len(n)):
        v = n[i].copy()
        if abs(v[2]) >= UPWARD:
            v = v if v[2] >= 0 else -v
        elif v[0] * (centre[0] - xyz[i, 0]) + v[1] * (centre[1] - xyz[i, 1]) < 0:
            v = -v
        np.testing.assert_array_equal(got[i], v)


def test_non_finite_points_get_zero_normals_and_the_rest_are_unaffected():
    xyz, _ = _box_room(0.04)
    bad = xyz.copy()
    bad[::7] = np.nan
    got = estimate_normals(bad)
    assert (got[::7] == 0).all()
    keep = np.isfinite(bad).all(axis=1)
    assert (np.linalg.norm(got[keep], axis=1) > 0.99).all()
    assert estimate_normals(np.full((5, 3), np.nan)).shape == (5, 3)


def _wall_scan() -> Scan:
    """A tilted wall plane (normal (cos 30, sin 30, 0)), rows 0 .. 29,999, and a floor."""
    rng = np.random.default_rng(5)
    u, z = rng.uniform(0, 3, 30_000), rng.uniform(0.05, 2.0, 30_000)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    wall = np.c_[1.0 - s * u, c * u, z]  # points p with p . (c, s, 0) = c
    floor = np.c_[rng.uniform(-2, 2, 30_000), rng.uniform(0, 3, 30_000), np.zeros(30_000)]
    return Scan(xyz=np.r_[wall, floor].astype(np.float32))


def test_training_blocks_rotate_and_flip_normals_with_their_points():
    scan = _wall_scan()
    config = BlockConfig(num_points=2048, use_normals=True, use_rgb=False)
    assert config.feature_names[-3:] == ("nx", "ny", "nz") and config.num_features == 9
    sampler = BlockSampler(scan, config, AugmentConfig(scale=(1.0, 1.0), dropout=0.0))
    checked = 0
    for seed in range(12):
        b = sampler.sample(np.random.default_rng(seed))
        n = b.features[:, 6:9].astype(np.float64)
        wall = (np.abs(n[:, 2]) < 0.1) & (b.xyz[:, 2] > b.xyz[:, 2].min() + 0.2)  # away from the floor
        if wall.sum() < 200:
            continue
        # the wall's points, rotated and flipped as the block was, still lie in the plane the
        # (equally rotated and flipped) normal describes, and the floor's normal stays up
        d = np.einsum("ij,ij->i", b.xyz[wall].astype(np.float64), n[wall])
        assert np.ptp(d) < 0.02
        p = scan.xyz[b.indices].astype(np.float64)
        open_floor = (b.indices >= 30_000) & (np.abs(p[:, 0] * np.cos(np.radians(30)) + p[:, 1] * np.sin(np.radians(30))
                                                     - np.cos(np.radians(30))) > 0.15)
        assert np.allclose(n[open_floor], [0, 0, 1], atol=0.02)
        checked += 1
    assert checked >= 3


def test_inference_blocks_take_the_scans_normals_and_refuse_a_scan_prepared_without():
    scan = _wall_scan()
    config = BlockConfig(num_points=1024, use_normals=True)
    tiling = tile(scan, config)
    _, feats = tiling.batch(0, 3)
    np.testing.assert_array_equal(feats[..., 9:12], tiling.prep.normals[tiling.indices[:3]])
    assert tiling.prep.with_normals() is tiling.prep  # estimated once
    plain = PreparedScan.from_scan(scan)
    assert plain.normals is None and tile(plain, BlockConfig(num_points=1024)).prep.normals is None  # not asked, not estimated
    with pytest.raises(ValueError, match="normals"):
        from icm3d_cli.data.blocks import block_features

        idx = np.arange(4)
        block_features(plain, idx, plain.xyz[idx], plain.xyz[idx], config)
