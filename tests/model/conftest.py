"""Synthetic labelled blocks made at test time."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.model.config import ModelConfig, PointNet2Spec, PointNetSpec


def make_block(n: int = 2048, num_instances: int = 4, seed: int = 0, floor_fraction: float = 0.25):
    """A 1 x 1 x 1 m block: a floor (instance 0, class 1) and ``num_instances`` blobs (classes 2..)
    on well-separated lattice sites, so no two instances share a centroid cube or touch each other's
    centre regions. Returns ``(xyz (N, 3) float32, features (N, 9) float32, instance, semantic)``."""
    rng = np.random.default_rng(seed)
    sites = np.array([(x, y) for x in (0.2, 0.5, 0.8) for y in (0.2, 0.5, 0.8)])
    sites = sites[rng.permutation(len(sites))[:num_instances]]
    n_floor = int(n * floor_fraction)
    per = (n - n_floor) // num_instances
    xyz = [np.c_[rng.random((n_floor, 2)), np.zeros(n_floor)]]
    instance = [np.zeros(n_floor, np.int32)]
    semantic = [np.ones(n_floor, np.int32)]
    for k, (x, y) in enumerate(sites):
        m = per if k < num_instances - 1 else n - n_floor - per * (num_instances - 1)
        size = rng.uniform(0.06, 0.12, 3)
        centre = np.array([x, y, 0.15 + 0.6 * rng.random()])
        xyz.append(centre + (rng.random((m, 3)) - 0.5) * 2 * size)
        instance.append(np.full(m, k + 1, np.int32))
        semantic.append(np.full(m, 2 + k % 3, np.int32))
    xyz = np.concatenate(xyz).astype(np.float32)
    xyz[0] = (0.0, 0.0, 0.0)
    xyz[1] = (1.0, 1.0, 1.0)  # pin the grid bounds to the unit box (two unlabelled floor points)
    instance = np.concatenate(instance)
    semantic = np.concatenate(semantic)
    instance[1] = 0
    semantic[1] = -1
    rgb = rng.random((n, 3)).astype(np.float32)
    features = np.c_[xyz - xyz.mean(0), rgb, xyz].astype(np.float32)
    perm = rng.permutation(n)
    return xyz[perm], features[perm], instance[perm], semantic[perm]


def fit_block(net, features, nb, targets, weights, steps: int, lr: float = 1e-2) -> list[float]:
    """``steps`` Adam steps of ``net`` on one block; returns the total loss of every step."""
    import torch

    from icm3d_cli.model.losses import compute_losses

    opt = torch.optim.Adam(net.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        net.train()
        terms = compute_losses(net(features, nb), [targets], weights)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        losses.append(float(terms["total"].detach()))
    return losses


def small_pointnet2(points: int = 1024, **changes) -> ModelConfig:
    spec = PointNet2Spec(
        npoints=(256, 64, 16, 4),
        radii=(0.1, 0.2, 0.4, 0.8),
        nsamples=(16, 16, 16, 8),
        sa_mlps=((16, 16, 32), (32, 32, 64), (64, 64, 96), (96, 96, 128)),
        fp_mlps=((96,), (96,), (64,), (64, 64)),
    )
    return ModelConfig(points_per_block=points, pointnet2=spec, num_classes=5,
                       class_names=("a", "b", "c", "d", "e"), **changes)


def small_pointnet(points: int = 1024, **changes) -> ModelConfig:
    spec = PointNetSpec(local=(32, 32), global_=(32, 64, 128), seg=(128, 64))
    return ModelConfig(backbone="pointnet", points_per_block=points, pointnet=spec, num_classes=5,
                       class_names=("a", "b", "c", "d", "e"), **changes)


@pytest.fixture
def block():
    return make_block()
