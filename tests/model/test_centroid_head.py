"""The centroid project head (``project_head = "centroid"``, not the paper's): its maps against a
naive loop, its oracle (true centres give back the targets), its losses, config and box margin
(fitting one block: tests/model/test_overfit.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from icm3d_cli.model.config import ConfigError, ModelConfig
from icm3d_cli.model.decode import DecodeSettings, decode_block
from icm3d_cli.model.heads import CENTROID_SHARPNESS, CentroidProjectHead, centre_map_logits
from icm3d_cli.model.layers import run
from icm3d_cli.model.losses import LossWeights, centroid_losses, compute_losses
from icm3d_cli.model.network import NetworkOutputs, Predictions, build_network
from icm3d_cli.model.neighbours import compute_neighbourhoods
from icm3d_cli.model.targets import build_targets

from .conftest import make_block, small_pointnet2


def _naive_maps(centre: np.ndarray, half: np.ndarray, objectness: np.ndarray, ns: int, s: float) -> np.ndarray:
    out = np.zeros((len(centre), 3, ns))
    for i in range(len(centre)):
        for ax in range(3):
            for a in range(ns):
                box = 1 / (1 + np.exp(-s * (half[i, ax] - abs(centre[i, ax] - (a + 0.5)))))
                gate = 1 / (1 + np.exp(-objectness[i, 0]))
                out[i, ax, a] = min(box, gate)
    return out


def _maps_by_hand(raw: torch.Tensor, nb, num_cubes: int = 10, margin: float = 0.0, shift: float = 0.0) -> torch.Tensor:
    """The head's map logits from its raw outputs ``raw (B, N, 7)`` (offset, half-width, objectness)."""
    centre = (nb.xyz + raw[..., :3] - nb.grid_min[:, None]) / nb.cube_size[:, None]
    half = F.softplus(raw[..., 3:6]) + 0.5 + margin
    return centre_map_logits(centre, half, raw[..., 6:7] + shift, num_cubes)


def test_centre_maps_match_naive_loop():
    rng = np.random.default_rng(0)
    centre = rng.uniform(-1, 9, (40, 3))
    half = rng.uniform(0.5, 3, (40, 3))
    objectness = rng.normal(0, 3, (40, 1))
    logits = centre_map_logits(torch.from_numpy(centre), torch.from_numpy(half), torch.from_numpy(objectness), 8)
    assert logits.shape == (40, 3, 8)
    np.testing.assert_allclose(torch.sigmoid(logits).numpy(), _naive_maps(centre, half, objectness, 8, CENTROID_SHARPNESS),
                               rtol=1e-6, atol=1e-9)


def test_true_centres_give_back_the_project_targets():
    """Oracle: each point's box centred on its instance's target range with the range's half-width,
    objectness on for instance points and off otherwise, lights exactly the target columns; fed to
    the decoder these maps give back every instance."""
    config = small_pointnet2(num_cubes=10)
    xyz, _, instance, semantic = make_block(n=1024, num_instances=4, seed=3)
    t = build_targets(xyz, instance, semantic, config)
    inverse = np.searchsorted(t.instance_ids, instance)
    has = instance > 0
    lo = np.where(has[:, None], t.cube_lo[np.minimum(inverse, len(t.instance_ids) - 1)], 0)
    hi = np.where(has[:, None], t.cube_hi[np.minimum(inverse, len(t.instance_ids) - 1)], 0)
    centre = torch.from_numpy((lo + hi + 1) / 2.0)
    half = torch.from_numpy((hi - lo + 1) / 2.0)
    objectness = torch.from_numpy(np.where(has, 20.0, -20.0)[:, None])
    prob = torch.sigmoid(centre_map_logits(centre, half, objectness, 10))
    np.testing.assert_array_equal((prob > 0.5).numpy(), t.proj.numpy() > 0.5)
    sem = F.one_hot(torch.from_numpy(np.maximum(semantic, 0)).long(), config.num_classes).float()
    pred = Predictions(sem_prob=sem, cube_score=t.score, proj=prob.float())
    found = decode_block(pred, DecodeSettings.from_config(config))
    assert len(found) == len(t.instance_ids)
    for k in t.instance_ids:
        gt = set(np.flatnonzero(instance == k).tolist())
        assert max(len(gt & set(f.points.tolist())) / len(gt | set(f.points.tolist())) for f in found) >= 0.99


def test_head_draws_maps_from_its_offsets_on_the_block_grid():
    config = small_pointnet2(num_cubes=10, project_head="centroid")
    xyz, *_ = make_block(n=512, seed=1)
    nb = compute_neighbourhoods(xyz, config)
    head = CentroidProjectHead(64, (32,), 10).eval()
    feats = torch.randn(1, len(xyz), 64)
    with torch.no_grad():
        proj, offset, objectness = head(feats, nb)
    assert proj.shape == (1, len(xyz), 3, 10) and offset.shape == (1, len(xyz), 3) and objectness.shape == (1, len(xyz), 1)
    with torch.no_grad():
        proj, offset, objectness = head(feats, nb)
        raw = run(head.layers, feats)  # offset 3, half-width 3, objectness 1
    torch.testing.assert_close(proj, _maps_by_hand(raw, nb))
    torch.testing.assert_close(offset, raw[..., :3])
    torch.testing.assert_close(objectness, raw[..., 6:7])


def test_centroid_losses_match_their_definition():
    config = small_pointnet2(num_cubes=10)
    xyz, _, instance, semantic = make_block(n=256, num_instances=3, seed=2)
    t = build_targets(xyz, instance, semantic, config)
    has = instance > 0
    # the offset targets point at the instance centroids
    for k, c in zip(t.instance_ids, t.centroid):
        np.testing.assert_allclose(xyz[instance == k] + t.offset.numpy()[instance == k], np.broadcast_to(c, (int((instance == k).sum()), 3)), atol=1e-5)
    assert (t.offset.numpy()[~has] == 0).all()
    rng = np.random.default_rng(0)
    offset = torch.from_numpy(rng.normal(0, 0.3, (1, 256, 3)).astype(np.float32))
    logit = torch.from_numpy(rng.normal(0, 2, (1, 256, 1)).astype(np.float32))
    out = NetworkOutputs(sem_logits=torch.zeros(1, 256, 5), score_logits=torch.zeros(1, 1000),
                         proj_logits=torch.zeros(1, 256, 3, 10), offset=offset, objectness=logit)
    l_offset, l_obj = centroid_losses(out, [t])
    err = np.abs(offset.numpy()[0] - t.offset.numpy()).sum(1)
    assert float(l_offset) == pytest.approx(err[has].mean(), rel=1e-5)
    p = 1 / (1 + np.exp(-logit.numpy()[0, :, 0].astype(np.float64)))
    y = has.astype(np.float64)
    assert float(l_obj) == pytest.approx(-(y * np.log(p) + (1 - y) * np.log(1 - p)).mean(), rel=1e-5)
    exact = NetworkOutputs(sem_logits=out.sem_logits, score_logits=out.score_logits, proj_logits=out.proj_logits,
                           offset=t.offset[None], objectness=logit)
    assert float(centroid_losses(exact, [t])[0]) == 0.0
    terms = compute_losses(out, [t], LossWeights(offset=2.0, objectness=0.5))
    rest = terms["score"] + terms["category"] + terms["semantic"]
    assert float(terms["total"]) == pytest.approx(float(rest + 2.0 * l_offset + 0.5 * l_obj), rel=1e-6)


def test_ignore_unlabelled_leaves_unlabelled_rows_out_of_objectness():
    config = small_pointnet2(num_cubes=10)
    xyz, _, instance, semantic = make_block(n=256, num_instances=3, seed=2)
    semantic = semantic.copy()
    semantic[np.flatnonzero(instance == 0)[::2]] = -1
    t = build_targets(xyz, instance, semantic, config)
    rng = np.random.default_rng(1)
    logit = torch.from_numpy(rng.normal(0, 2, (1, 256, 1)).astype(np.float32))
    offset = torch.from_numpy(rng.normal(0, 0.3, (1, 256, 3)).astype(np.float32))
    out = NetworkOutputs(sem_logits=torch.zeros(1, 256, 5), score_logits=torch.zeros(1, 1000),
                         proj_logits=torch.zeros(1, 256, 3, 10), offset=offset, objectness=logit)
    keep = (semantic >= 0) | (instance > 0)
    p = 1 / (1 + np.exp(-logit.numpy()[0, :, 0].astype(np.float64)))
    y = (instance > 0).astype(np.float64)
    bce = -(y * np.log(p) + (1 - y) * np.log(1 - p))
    plain, ignored = centroid_losses(out, [t]), centroid_losses(out, [t], ignore_unlabelled=True)
    assert float(ignored[1]) == pytest.approx(bce[keep].mean(), rel=1e-5)
    assert float(plain[1]) == pytest.approx(bce.mean(), rel=1e-5)
    assert float(ignored[0]) == float(plain[0])  # the offset term only ever reads instance rows
    terms = compute_losses(out, [t], LossWeights(ignore_unlabelled=True))
    assert float(terms["objectness"]) == pytest.approx(bce[keep].mean(), rel=1e-5)


def test_offset_beta_makes_the_offset_term_a_huber_loss():
    """``offset_beta > 0``: per axis ``0.5 e^2 / beta`` under ``beta``, ``|e| - beta / 2`` above it,
    summed over axes and averaged over instance points, as written out by hand; so small errors
    pull less than under L1 and large ones as much."""
    config = small_pointnet2(num_cubes=10)
    xyz, _, instance, semantic = make_block(n=256, num_instances=3, seed=4)
    t = build_targets(xyz, instance, semantic, config)
    has = instance > 0
    rng = np.random.default_rng(1)
    offset = torch.from_numpy(rng.normal(0, 0.4, (1, 256, 3)).astype(np.float32))
    out = NetworkOutputs(sem_logits=torch.zeros(1, 256, 5), score_logits=torch.zeros(1, 1000),
                         proj_logits=torch.zeros(1, 256, 3, 10), offset=offset, objectness=torch.zeros(1, 256, 1))
    e = np.abs(offset.numpy()[0].astype(np.float64) - t.offset.numpy())
    for beta in (0.1, 0.5):
        huber = np.where(e < beta, 0.5 * e ** 2 / beta, e - 0.5 * beta).sum(1)
        assert float(centroid_losses(out, [t], beta)[0]) == pytest.approx(huber[has].mean(), rel=1e-5)
        terms = compute_losses(out, [t], LossWeights(offset_beta=beta))
        assert float(terms["offset"]) == pytest.approx(huber[has].mean(), rel=1e-5)
    assert (np.abs(e) > 0.1).any() and (np.abs(e) < 0.1).any()  # both sides of the bend are exercised
    assert float(centroid_losses(out, [t], 0.0)[0]) == pytest.approx(e.sum(1)[has].mean(), rel=1e-5)
    with pytest.raises(ValueError, match="offset_beta"):
        LossWeights(offset_beta=-0.1)


def test_project_head_setting_is_checked():
    assert ModelConfig().project_head == "mlp"
    with pytest.raises(ConfigError, match="project_head"):
        ModelConfig(project_head="boxes")
    with pytest.raises(ConfigError, match="project_head"):
        ModelConfig(paradigm="flatten", project_head="centroid")
    config = ModelConfig.from_dict({"project_head": "centroid"})
    assert ModelConfig.from_dict(config.to_dict()) == config


def test_every_centroid_head_parameter_gets_a_gradient():
    config = small_pointnet2(num_cubes=8, project_head="centroid")
    xyz, feats, instance, semantic = make_block(n=1024, seed=4)
    nb = compute_neighbourhoods(xyz, config)
    net = build_network(config).train()
    terms = compute_losses(net(torch.from_numpy(feats)[None], nb), [build_targets(xyz, instance, semantic, config)])
    terms["total"].backward()
    missing = [n for n, p in net.named_parameters() if n.startswith("category.")
               and (p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0)]
    assert not missing  # every instance-head parameter gets a finite, non-zero gradient
    assert {"offset", "objectness"} <= set(terms)


def _plain_and_variant(seed: int, **setting):
    """A block's neighbourhoods, a fresh head, the same head with an inference ``setting``, and
    random features."""
    config = small_pointnet2(num_cubes=10, project_head="centroid")
    xyz, *_ = make_block(n=512, seed=seed)
    nb = compute_neighbourhoods(xyz, config)
    torch.manual_seed(0)
    plain = CentroidProjectHead(64, (32,), 10)
    variant = CentroidProjectHead(64, (32,), 10, **setting)
    variant.load_state_dict(plain.state_dict())
    return config, nb, plain, variant, torch.randn(1, len(xyz), 64)


def test_box_margin_widens_the_boxes_at_inference_only():
    config, nb, plain, wide, feats = _plain_and_variant(1, box_margin=2.0)
    with torch.no_grad():
        plain.train(), wide.train()
        torch.testing.assert_close(plain(feats, nb)[0], wide(feats, nb)[0])  # training: the margin is off
        plain.eval(), wide.eval()
        a, b = plain(feats, nb)[0], wide(feats, nb)[0]
        raw = run(plain.layers, feats)
    torch.testing.assert_close(b, _maps_by_hand(raw, nb, margin=2.0))
    lit_a, lit_b = torch.sigmoid(a) > 0.5, torch.sigmoid(b) > 0.5
    assert bool((lit_b | ~lit_a).all()) and int(lit_b.sum()) > int(lit_a.sum())  # wider, never narrower
    assert ModelConfig(project_head="centroid", centroid_box_margin=1.5).centroid_box_margin == 1.5
    with pytest.raises(ConfigError, match="centroid_box_margin"):
        ModelConfig(centroid_box_margin=-1.0)
    net = build_network(config.replace(centroid_box_margin=2.0))
    assert net.category.box_margin == 2.0


def test_point_xyz_feeds_each_points_place_in_the_block_to_the_head():
    """``centroid_point_xyz``: the head's MLP reads ``feats`` and then the point's position from the
    middle of its block's bounds (metres), so moving the points moves the offsets even with the
    backbone features held fixed; without it the MLP reads ``feats`` alone."""
    config = small_pointnet2(num_cubes=10, project_head="centroid", centroid_point_xyz=True)
    xyz, *_ = make_block(n=512, seed=5)
    nb = compute_neighbourhoods(xyz, config)
    torch.manual_seed(0)
    head = CentroidProjectHead(64, (32,), 10, point_xyz=True).eval()
    assert head.layers[0].linear.in_features == 67
    feats = torch.randn(1, len(xyz), 64)
    middle = (xyz.min(axis=0) + xyz.max(axis=0)) / 2
    with torch.no_grad():
        proj, offset, _ = head(feats, nb)
        raw = run(head.layers, torch.cat([feats, torch.from_numpy(xyz - middle)[None].float()], dim=-1))
    torch.testing.assert_close(offset, raw[..., :3])
    torch.testing.assert_close(proj, _maps_by_hand(raw, nb))
    shifted = compute_neighbourhoods(xyz * np.float32(1.5), config)
    with torch.no_grad():
        assert not torch.allclose(head(feats, shifted)[1], offset)
    assert build_network(config).category.point_xyz
    assert build_network(config.replace(centroid_point_xyz=False)).category.layers[0].linear.in_features == config.feature_channels


def test_detached_offsets_learn_from_the_offset_loss_alone():
    """With ``centroid_detach_offset`` the maps are unchanged but the category (Dice) loss no longer
    reaches the offsets; without it, it does."""
    config = small_pointnet2(num_cubes=8, project_head="centroid")
    xyz, feats, instance, semantic = make_block(n=1024, seed=4)
    nb = compute_neighbourhoods(xyz, config)
    target = [build_targets(xyz, instance, semantic, config)]
    torch.manual_seed(0)
    coupled = build_network(config).train()
    detached = build_network(config.replace(centroid_detach_offset=True)).train()
    detached.load_state_dict(coupled.state_dict())
    assert detached.category.detach_offset and not coupled.category.detach_offset
    grads = {}
    for name, net in (("coupled", coupled), ("detached", detached)):
        out = net(torch.from_numpy(feats)[None], nb)
        out.offset.retain_grad()
        terms = compute_losses(out, target)
        terms["category"].backward(retain_graph=True)
        grads[name] = torch.zeros_like(out.offset) if out.offset.grad is None else out.offset.grad.clone()
        out.offset.grad = None
        terms["offset"].backward()
        grads[name + " offset loss"] = out.offset.grad.clone()
        grads[name + " maps"] = out.proj_logits.detach()
    torch.testing.assert_close(grads["coupled maps"], grads["detached maps"])
    assert float(grads["coupled"].abs().sum()) > 0
    assert float(grads["detached"].abs().sum()) == 0.0
    torch.testing.assert_close(grads["coupled offset loss"], grads["detached offset loss"])


def test_objectness_shift_moves_the_gate_at_inference_only():
    config, nb, plain, strict, feats = _plain_and_variant(2, objectness_shift=-1.5)
    with torch.no_grad():
        plain.train(), strict.train()
        torch.testing.assert_close(plain(feats, nb)[0], strict(feats, nb)[0])  # training: no shift
        plain.eval(), strict.eval()
        (a, _, obj_a), (b, _, obj_b) = plain(feats, nb), strict(feats, nb)
        raw = run(plain.layers, feats)
    torch.testing.assert_close(b, _maps_by_hand(raw, nb, shift=-1.5))
    torch.testing.assert_close(obj_a, obj_b)  # the objectness the losses read stays raw
    lit_a, lit_b = torch.sigmoid(a) > 0.5, torch.sigmoid(b) > 0.5
    assert bool((lit_a | ~lit_b).all()) and int(lit_b.sum()) < int(lit_a.sum())  # stricter, never wider
    with pytest.raises(ConfigError, match="centroid_objectness_shift"):
        ModelConfig(centroid_objectness_shift=float("nan"))
    net = build_network(config.replace(centroid_objectness_shift=-1.5))
    assert net.category.objectness_shift == -1.5
