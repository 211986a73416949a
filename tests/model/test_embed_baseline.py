"""The embed-and-cluster baseline: discriminative loss and mean-shift against naive versions,
decoding of ideal embeddings, the network wiring, and a short overfit."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from icm3d_cli.model.cluster import bin_seeds, mean_shift
from icm3d_cli.model.decode import DecodeSettings, decode_block
from icm3d_cli.model.losses import LossWeights, compute_losses, discriminative_loss
from icm3d_cli.model.network import Predictions, build_network, infer
from icm3d_cli.model.neighbours import compute_neighbourhoods
from icm3d_cli.model.reference import forward_naive
from icm3d_cli.model.targets import build_targets

from .conftest import fit_block, make_block, small_pointnet2


def discriminative_naive(e: np.ndarray, inst: np.ndarray, dv: float, dd: float, reg: float) -> float:
    ids = [k for k in np.unique(inst) if k > 0]
    mus = {k: e[inst == k].mean(0) for k in ids}
    var = np.mean([np.mean([max(np.linalg.norm(mus[k] - p) - dv, 0) ** 2 for p in e[inst == k]]) for k in ids])
    pairs = [(a, b) for a, b in itertools.permutations(ids, 2)]
    dist = np.mean([max(2 * dd - np.linalg.norm(mus[a] - mus[b]), 0) ** 2 for a, b in pairs]) if pairs else 0.0
    return var + dist + reg * np.mean([np.linalg.norm(mus[k]) for k in ids])


def mean_shift_naive(x: np.ndarray, bw: float) -> np.ndarray:
    """Textbook flat-kernel mean-shift from the same bin seeds, brute-force distances."""
    modes, sizes = [], []
    for m in bin_seeds(x, bw):
        for _ in range(300):
            near = x[np.linalg.norm(x - m, axis=1) <= bw]
            new = near.mean(0)
            done = np.linalg.norm(new - m) < 1e-3 * bw
            m = new
            if done:
                break
        modes.append(m)
        sizes.append(len(near))
    order = np.argsort(-np.asarray(sizes), kind="stable")
    kept: list[np.ndarray] = []
    for i in order:
        if all(np.linalg.norm(modes[i] - k) > bw for k in kept):
            kept.append(modes[i])
    return np.argmin(np.linalg.norm(x[:, None] - np.asarray(kept)[None], axis=2), axis=1)


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    pairs = set(zip(a.tolist(), b.tolist()))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_discriminative_loss_matches_loops(seed):
    rng = np.random.default_rng(seed)
    e = rng.normal(size=(300, 5)).astype(np.float32)
    inst = rng.integers(0, 6, 300)
    for reg in (0.001, 0.5):
        got = discriminative_loss(torch.from_numpy(e), torch.from_numpy(inst), 0.5, 1.5, reg)
        assert float(got) == pytest.approx(discriminative_naive(e, inst, 0.5, 1.5, reg), rel=1e-5)


def test_discriminative_loss_zero_for_tight_far_clusters_and_no_instances():
    e = np.repeat(np.eye(3, 5) * 10, 50, axis=0).astype(np.float32)
    inst = np.repeat([1, 2, 3], 50)
    got = discriminative_loss(torch.from_numpy(e), torch.from_numpy(inst), 0.5, 1.5, 0.0)
    assert float(got) == 0.0
    reg = discriminative_loss(torch.from_numpy(e), torch.from_numpy(inst), 0.5, 1.5, 0.1)
    assert float(reg) == pytest.approx(0.1 * 10.0)  # only the regulariser: mean centre norm 10
    none = discriminative_loss(torch.from_numpy(e), torch.zeros(150, dtype=torch.long), 0.5, 1.5, 0.001)
    assert float(none) == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_mean_shift_matches_naive(seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-4, 4, (6, 5))[rng.integers(0, 6, 600)] + rng.normal(scale=0.3, size=(600, 5))
    labels, modes = mean_shift(x, 0.6)
    assert len(modes) == len(np.unique(labels)) >= 2
    assert same_partition(labels, mean_shift_naive(x, 0.6))


def test_mean_shift_keeps_a_tight_cluster_off_the_bin_centres():
    rng = np.random.default_rng(3)
    tight = 0.28 + rng.normal(scale=0.01, size=(50, 5))  # near a bin corner in 5-D (bandwidth 0.6)
    other = 3.0 + rng.normal(scale=0.01, size=(50, 5))
    labels, modes = mean_shift(np.concatenate([tight, other]), 0.6)
    assert len(modes) == 2 and same_partition(labels, np.repeat([0, 1], 50))
    alone, modes = mean_shift(tight, 0.6)
    assert len(modes) == 1 and (alone == 0).all()


def test_mean_shift_separates_distinct_blobs():
    rng = np.random.default_rng(7)
    centres = np.eye(5) * 3.0  # pairwise 4.2 apart, bandwidth 0.6
    truth = rng.integers(0, 5, 500)
    labels, modes = mean_shift(centres[truth] + rng.normal(scale=0.08, size=(500, 5)), 0.6)
    assert same_partition(labels, truth) and len(modes) == 5


def test_ideal_embeddings_decode_to_ground_truth():
    _, _, instance, semantic = make_block(n=2048, num_instances=4, seed=3)
    codes = np.eye(5, 5) * 3.0  # instance k (floor: 0) -> its own axis, 3 apart from every other
    embed = torch.from_numpy(codes[instance].astype(np.float32))
    sem = torch.nn.functional.one_hot(torch.from_numpy(np.maximum(semantic, 0)).long(), 5).float()
    found = decode_block(Predictions(sem_prob=sem, embed=embed), DecodeSettings(min_points=10))
    got = {frozenset(i.points.tolist()) for i in found}
    want = {frozenset(np.flatnonzero(instance == k).tolist()) for k in range(5)}
    assert got == want  # the floor is a cluster too: the baseline does not know stuff from things


def test_embed_network_wiring_matches_textbook_forward_and_has_no_score_head():
    config = small_pointnet2(num_cubes=8, paradigm="embed")
    xyz, feats, instance, semantic = make_block(n=1024, seed=1)
    nb = compute_neighbourhoods(xyz, config)
    net = build_network(config).eval()
    assert net.score is None
    features = torch.from_numpy(feats)[None]
    with torch.no_grad():
        fast, slow = net(features, nb), forward_naive(net, features, nb)
    assert fast.score_logits is None and fast.proj_logits is None
    assert fast.embed.shape == (1, 1024, config.embed_dim)
    torch.testing.assert_close(fast.embed, slow.embed, rtol=1e-4, atol=1e-4)
    terms = compute_losses(fast, [build_targets(xyz, instance, semantic, config)])
    assert float(terms["score"]) == 0.0 and float(terms["category"]) > 0


@pytest.mark.slow
def test_embed_overfits_one_block():
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        config = small_pointnet2(points=1024, num_cubes=10, paradigm="embed")
        xyz, feats, instance, semantic = make_block(n=1024, num_instances=4, seed=0)
        nb = compute_neighbourhoods(xyz, config)
        targets = build_targets(xyz, instance, semantic, config)
        features = torch.from_numpy(feats)[None]
        net = build_network(config)
        losses = fit_block(net, features, nb, targets, LossWeights(), 250)
        assert np.mean(losses[-10:]) < 0.2 * np.mean(losses[:10])
        found = decode_block(infer(net.eval(), features, nb).select(0), DecodeSettings.from_config(config))
        for k in targets.instance_ids:
            gt = set(np.flatnonzero(instance == k).tolist())
            ious = [len(gt & set(i.points.tolist())) / len(gt | set(i.points.tolist())) for i in found]
            assert ious and max(ious) >= 0.5, f"instance {k} not found (IoUs {ious})"
    finally:
        torch.set_num_threads(threads)
