"""Compiled neighbour searches against the naive pure-torch references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icm3d_cli.model import neighbours as nbm
from icm3d_cli.model import reference as ref
from icm3d_cli.model.grid import cube_centres, cube_grid

from .conftest import make_block, small_pointnet, small_pointnet2


def _cloud(n=800, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random((n, 3)) * [1.0, 1.0, 2.0]).astype(np.float32)


def test_fps_matches_naive_set():
    xyz = _cloud()
    got = nbm.farthest_point_sample(xyz, 200)
    want = ref.fps_naive(torch.from_numpy(xyz), 200).numpy()
    assert got.dtype == np.int64 and len(got) == 200
    assert set(got.tolist()) == set(want.tolist())
    assert 0 in set(got.tolist())


def test_fps_more_samples_than_points_repeats():
    xyz = _cloud(10)
    got = nbm.farthest_point_sample(xyz, 25)
    assert len(got) == 25 and set(got.tolist()) == set(range(10))


def test_fps_on_padded_block_keeps_its_size():
    """Inference pads small blocks by repeating points: fewer distinct points than samples."""
    distinct = _cloud(300)
    padded = distinct[np.arange(1000) % 300]
    got = nbm.farthest_point_sample(padded, 512)
    assert len(got) == 512 and set(padded[got].view("f4,f4,f4").ravel().tolist()) == set(distinct.view("f4,f4,f4").ravel().tolist())


def test_ball_query_matches_naive():
    xyz = _cloud()
    centres = xyz[nbm.farthest_point_sample(xyz, 100)]
    got = nbm.ball_query(xyz, centres, 0.15, 16)
    want = ref.ball_query_naive(torch.from_numpy(xyz), torch.from_numpy(centres), 0.15, 16).numpy()
    assert got.shape == (100, 16)
    np.testing.assert_array_equal(np.sort(got, 1), np.sort(want, 1))
    # padding repeats the nearest point (the centre itself)
    d = np.linalg.norm(xyz[got] - centres[:, None], axis=-1)
    assert (d <= 0.15 + 1e-6).all() and np.allclose(d[:, 0], 0)


def test_ball_query_far_centre_gets_nearest_point():
    xyz = _cloud(50)
    far = np.array([[10.0, 10.0, 10.0]], np.float32)
    got = nbm.ball_query(xyz, far, 0.1, 4)
    nearest = np.argmin(np.linalg.norm(xyz - far, axis=1))
    assert (got == nearest).all()


def test_three_nn_matches_naive():
    xyz = _cloud()
    coarse = xyz[nbm.farthest_point_sample(xyz, 64)]
    idx, w = nbm.three_nn(xyz, coarse)
    ridx, rw = ref.three_nn_naive(torch.from_numpy(xyz), torch.from_numpy(coarse))
    np.testing.assert_array_equal(idx, ridx.numpy())
    np.testing.assert_allclose(w, rw.numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-5)


def test_three_nn_with_two_coarse_points_pads_zero_weight():
    xyz = _cloud(20)
    idx, w = nbm.three_nn(xyz, xyz[:2])
    assert idx.shape == (20, 3) and np.allclose(w[:, 2], 0) and np.allclose(w.sum(1), 1)


def test_knn_matches_naive():
    xyz = _cloud()
    gmin, size = cube_grid(xyz, 8)
    q = cube_centres(gmin, size, 8)
    got = nbm.knn(xyz, q, 32)
    want = ref.knn_naive(torch.from_numpy(xyz), torch.from_numpy(q), 32).numpy()
    np.testing.assert_array_equal(np.sort(got, 1), np.sort(want, 1))


def test_compute_neighbourhoods_matches_naive_pipeline():
    xyz, *_ = make_block(n=1024, seed=3)
    config = small_pointnet2(num_cubes=10)
    fast = nbm.compute_neighbourhoods(xyz, config)
    slow = ref.neighbourhoods_naive(xyz, config)
    assert fast.batch_size == 1
    for level in range(4):
        a = fast.level_xyz[level][0].numpy()
        b = slow.level_xyz[level][0].numpy()
        # same sampled set (order may differ): compare sorted rows
        np.testing.assert_array_equal(a[np.lexsort(a.T)], b[np.lexsort(b.T)])
        assert fast.group_idx[level].shape == slow.group_idx[level].shape
        assert fast.interp_idx[level].shape == (1, len(fast.xyz[0]) if level == 0 else config.pointnet2.npoints[level - 1], 3)
    np.testing.assert_array_equal(np.sort(fast.cube_idx[0].numpy(), 1), np.sort(slow.cube_idx[0].numpy(), 1))
    assert fast.cube_idx.shape == (1, 1000, 32)


def test_pointnet_neighbourhoods_have_no_levels_and_stack():
    xyz, *_ = make_block(n=512, seed=1)
    config = small_pointnet(points=512)
    nb = nbm.compute_batch([xyz, xyz[::-1].copy()], config)
    assert nb.level_xyz == () and nb.batch_size == 2
    assert nb.cube_idx.shape == (2, config.num_cube_total, 32)
    assert nb.select(1).xyz.shape == (1, 512, 3)


@pytest.mark.parametrize("rows", [None, 1024])
def test_without_cubes_only_the_cube_table_is_left_out(rows):
    """``cubes=False`` (a decoder that reads no cube scores): an empty ``(1, 0, Kc)`` cube table,
    every other tensor as with it, for full and for distinct-row (padded) blocks alike."""
    xyz, *_ = make_block(n=1024 if rows is None else 300, seed=4)
    config = small_pointnet2(num_cubes=10)
    full = nbm.compute_neighbourhoods(xyz, config, rows)
    lean = nbm.compute_neighbourhoods(xyz, config, rows, cubes=False)
    assert full.cube_idx.shape[1] == 1000 and lean.cube_idx.shape == (1, 0, 32)
    for a, b in zip(full.tensors(), lean.tensors()):
        if a is not full.cube_idx:
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert nbm.compute_batch([xyz, xyz], config, cubes=False).cube_idx.shape == (2, 0, 32)


def test_row_multiplicity_counts_the_cyclic_copies():
    assert nbm.row_multiplicity(3, 8).tolist() == [3, 3, 2]
    assert nbm.row_multiplicity(5, 5).tolist() == [1] * 5
    for n, rows in ((7, 100), (300, 4096), (1, 9)):
        np.testing.assert_array_equal(nbm.row_multiplicity(n, rows), np.bincount(np.arange(rows) % n, minlength=n))
    with pytest.raises(ValueError):
        nbm.row_multiplicity(10, 5)


def _interpolation(idx: np.ndarray, weight: np.ndarray, rows: int, cols: int, fold: int) -> np.ndarray:
    """The dense ``(rows, cols)`` matrix of a 3-NN table's first ``rows`` rows, columns folded
    modulo ``fold`` (copies onto their point)."""
    m = np.zeros((rows, cols))
    np.add.at(m, (np.repeat(np.arange(rows), 3), idx[:rows].reshape(-1) % fold), weight[:rows].reshape(-1))
    return m


@pytest.mark.parametrize("distinct", [1, 2, 3, 5, 20, 60, 100, 255, 700, 1023, 1024])
def test_distinct_rows_stand_for_the_padded_block_exactly(distinct):
    """A block padded to N rows by cycling its points, and the same block given as its distinct
    points with ``rows=N``. Level by level, the padded block's centres are the distinct ones
    cycled; its groups are the same sets of points (all a max-pool sees); its 3-NN
    interpolation is the same linear map once copies are folded onto their point; its cube
    neighbours are the same multisets (what a mean pool sees)."""
    config = small_pointnet2(num_cubes=6)  # centres per level 256, 64, 16, 4
    rows = config.points_per_block
    xyz, *_ = make_block(n=rows, seed=distinct)
    points = xyz[:distinct]
    padded = nbm.compute_neighbourhoods(points[np.arange(rows) % distinct], config)
    fast = nbm.compute_neighbourhoods(points, config, rows=rows)
    assert fast.xyz.shape == (1, distinct, 3)
    below = distinct  # distinct points of the level below
    for level, num in enumerate(config.pointnet2.npoints):
        centres_pad, centres = padded.level_xyz[level][0].numpy(), fast.level_xyz[level][0].numpy()
        n = len(centres)
        assert n == min(num, below)
        np.testing.assert_array_equal(centres_pad, centres[np.arange(num) % n])
        p, f = padded.group_idx[level][0].numpy() % below, fast.group_idx[level][0].numpy()
        assert [set(r) for r in f.tolist()] == [set(r) for r in p[:n].tolist()]
        if level == 0:  # only as many group slots as the distinct points can fill
            k = config.pointnet2.nsamples[0]
            assert f.shape[1] == (min(-(-k // (rows // distinct)), distinct) if distinct < rows else k)
        a = _interpolation(padded.interp_idx[level][0].numpy(), padded.interp_weight[level][0].numpy(), below, n, n)
        b = _interpolation(fast.interp_idx[level][0].numpy(), fast.interp_weight[level][0].numpy(), below, n, n)
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-7)
        below = n
    np.testing.assert_array_equal(np.sort(fast.cube_idx[0].numpy(), 1), np.sort(padded.cube_idx[0].numpy() % distinct, 1))
    np.testing.assert_array_equal(fast.grid_min.numpy(), padded.grid_min.numpy())


def test_three_nn_with_copies_counts_each_copy():
    coarse = _cloud(4)
    dense = _cloud(30, seed=2)
    copies = nbm.row_multiplicity(4, 9)  # 3, 2, 2, 2 copies
    want_idx, want_w = nbm.three_nn(dense, coarse[np.arange(9) % 4])
    idx, w = nbm.three_nn(dense, coarse, multiplicity=copies)
    np.testing.assert_allclose(_interpolation(idx, w, 30, 4, 4), _interpolation(want_idx, want_w, 30, 4, 4), rtol=1e-6)
    one = nbm.row_multiplicity(1, 2)  # fewer copies than slots: zero-weight padding, as without
    idx1, w1 = nbm.three_nn(dense, coarse[:1], multiplicity=one)
    assert (idx1 == 0).all() and np.allclose(w1.sum(1), 1) and np.allclose(w1[:, 2], 0)


def test_knn_with_fewer_rows_than_neighbours_cycles_like_the_padded_rows():
    points = _cloud(5)
    queries = _cloud(7, seed=1)
    copies = nbm.row_multiplicity(5, 12)
    padded = points[np.arange(12) % 5]
    want = nbm.knn(padded, queries, 32) % 5
    got = nbm.knn(points, queries, 32, multiplicity=copies)
    np.testing.assert_array_equal(np.sort(got, 1), np.sort(want, 1))
