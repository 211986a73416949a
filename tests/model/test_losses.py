"""Loss terms against explicit loops."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from icm3d_cli.model.config import ModelConfig
from icm3d_cli.model.losses import LossWeights, compute_losses, dice_loss
from icm3d_cli.model.network import NetworkOutputs
from icm3d_cli.model.targets import build_targets

from .conftest import make_block


def _dice_loop(pred, target):
    losses = []
    for j in range(pred.shape[1]):
        num = sum(float(pred[i, j] * target[i, j]) for i in range(pred.shape[0]))
        den = sum(float(pred[i, j] ** 2) for i in range(pred.shape[0])) + sum(float(target[i, j] ** 2) for i in range(pred.shape[0]))
        losses.append(1 - 2 * num / (den + 1e-6))
    return sum(losses) / len(losses)


def test_dice_matches_loop_and_is_zero_for_perfect_masks():
    torch.manual_seed(0)
    pred = torch.rand(30, 4)
    target = (torch.rand(30, 4) > 0.5).float()
    assert float(dice_loss(pred, target)) == pytest.approx(_dice_loop(pred, target), rel=1e-5)
    assert float(dice_loss(target, target)) == pytest.approx(0.0, abs=1e-5)
    assert float(dice_loss(pred[:, :0], target[:, :0])) == 0.0


def _outputs(n, ns, classes, batch, paradigm, seed=0):
    g = torch.Generator().manual_seed(seed)
    return NetworkOutputs(
        score_logits=torch.randn(batch, ns ** 3, generator=g),
        sem_logits=torch.randn(batch, n, classes, generator=g),
        proj_logits=torch.randn(batch, n, 3, ns, generator=g) if paradigm == "project" else None,
        flat_logits=torch.randn(batch, n, ns ** 3, generator=g) if paradigm == "flatten" else None,
    )


def test_project_losses_match_loops():
    config = ModelConfig(num_cubes=6, num_classes=5, class_names=tuple("abcde"))
    blocks = [make_block(n=300, seed=s) for s in (0, 1)]
    targets = [build_targets(x, i, s, config) for x, _, i, s in blocks]
    out = _outputs(300, 6, 5, 2, "project")
    terms = compute_losses(out, targets, LossWeights(score=2.0, category=0.5, semantic=1.0))
    cate = []
    for b, t in enumerate(targets):
        total = 0.0
        for ax in range(3):
            cols = [a for a in range(6) if t.axis_positive[ax, a]]
            total += _dice_loop(torch.sigmoid(out.proj_logits[b][:, ax, cols]), t.proj[:, ax, cols])
        cate.append(total)
    assert float(terms["category"]) == pytest.approx(np.mean(cate), rel=1e-4)
    bce = np.mean([float(F.binary_cross_entropy(torch.sigmoid(out.score_logits[b]), t.score)) for b, t in enumerate(targets)])
    assert float(terms["score"]) == pytest.approx(bce, rel=1e-4)
    sem = torch.cat([t.semantic for t in targets])
    logits = out.sem_logits.reshape(-1, 5)
    valid = sem >= 0
    ce = float(-(F.log_softmax(logits[valid], -1)[torch.arange(int(valid.sum())), sem[valid]]).mean())
    assert float(terms["semantic"]) == pytest.approx(ce, rel=1e-5)
    assert float(terms["total"]) == pytest.approx(2.0 * bce + 0.5 * np.mean(cate) + ce, rel=1e-4)


def test_project_bce_covers_every_column_and_is_off_by_default():
    config = ModelConfig(num_cubes=6, num_classes=5, class_names=tuple("abcde"))
    blocks = [make_block(n=200, seed=s) for s in (4, 5)]
    targets = [build_targets(x, i, s, config) for x, _, i, s in blocks]
    out = _outputs(200, 6, 5, 2, "project", seed=1)
    plain = compute_losses(out, targets)
    assert "category_bce" not in plain
    terms = compute_losses(out, targets, LossWeights(category_bce=0.7))
    per_block = []
    for b, t in enumerate(targets):
        p = torch.sigmoid(out.proj_logits[b]).double()
        g = t.proj.double()
        per_block.append(float(-(g * torch.log(p) + (1 - g) * torch.log(1 - p)).mean()))
    assert float(terms["category_bce"]) == pytest.approx(np.mean(per_block), rel=1e-5)
    assert float(terms["total"]) == pytest.approx(float(plain["total"]) + 0.7 * np.mean(per_block), rel=1e-5)


def test_flatten_loss_uses_positive_columns_only():
    config = ModelConfig(num_cubes=6, paradigm="flatten", num_classes=5, class_names=tuple("abcde"))
    x, _, i, s = make_block(n=300, seed=3)
    t = build_targets(x, i, s, config, with_flatten=True)
    out = _outputs(300, 6, 5, 1, "flatten")
    cols = torch.nonzero(t.flat.sum(0) > 0).squeeze(1)
    want = _dice_loop(torch.sigmoid(out.flat_logits[0][:, cols]), t.flat[:, cols])
    assert float(compute_losses(out, [t])["category"]) == pytest.approx(want, rel=1e-4)


def test_block_without_instances_and_all_ignored_semantics():
    config = ModelConfig(num_cubes=4, num_classes=5, class_names=tuple("abcde"))
    x = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    t = build_targets(x, np.zeros(50, int), np.full(50, -1), config)
    out = _outputs(50, 4, 5, 1, "project")
    out.proj_logits.requires_grad_(True)
    terms = compute_losses(out, [t])
    assert float(terms["category"].detach()) == 0.0 and float(terms["semantic"].detach()) == 0.0
    assert float(terms["score"]) > 0
    terms["total"].backward()
    assert out.proj_logits.grad is not None and torch.isfinite(out.proj_logits.grad).all()  # no 0/0 from empty Dice


@pytest.mark.parametrize("paradigm", ["project", "flatten"])
def test_ignore_unlabelled_leaves_unlabelled_rows_out_of_the_instance_terms(paradigm):
    """With ``ignore_unlabelled``, Dice and the project BCE are those of the block without its
    unlabelled background rows (semantic -1, no instance), whose logits then get no gradient;
    labelled background (walls) and instance rows still count. Off, every row counts."""
    config = ModelConfig(num_cubes=6, paradigm=paradigm, num_classes=5, class_names=tuple("abcde"))
    x, _, inst, sem = make_block(n=300, seed=6)
    sem = sem.copy()
    rng = np.random.default_rng(0)
    background = np.flatnonzero(inst == 0)
    sem[rng.choice(background, len(background) // 2, replace=False)] = -1
    sem[np.flatnonzero(inst > 0)[:5]] = -1  # an instance row without a class still counts
    t = build_targets(x, inst, sem, config, with_flatten=paradigm == "flatten")
    keep = torch.from_numpy(np.flatnonzero((sem >= 0) | (inst > 0)))
    assert 0 < len(keep) < 300
    out = _outputs(300, 6, 5, 1, paradigm, seed=2)
    logits = out.proj_logits if paradigm == "project" else out.flat_logits
    logits.requires_grad_(True)
    weights = LossWeights(ignore_unlabelled=True, category_bce=0.5)
    terms = compute_losses(out, [t], weights)
    ref = logits.detach()[0][keep]
    if paradigm == "project":
        want = sum(_dice_loop(torch.sigmoid(ref[:, ax, cols]), t.proj[keep][:, ax, cols])
                   for ax in range(3) for cols in [[a for a in range(6) if t.axis_positive[ax, a]]])
        p, g = torch.sigmoid(ref).double(), t.proj[keep].double()
        bce = float(-(g * torch.log(p) + (1 - g) * torch.log(1 - p)).mean())
        assert float(terms["category_bce"].detach()) == pytest.approx(bce, rel=1e-5)
    else:
        cols = torch.nonzero(t.flat.sum(0) > 0).squeeze(1)
        want = _dice_loop(torch.sigmoid(ref[:, cols]), t.flat[keep][:, cols])
    assert float(terms["category"].detach()) == pytest.approx(want, rel=1e-4)
    (terms["category"] + terms.get("category_bce", 0.0)).backward()
    dropped = np.setdiff1d(np.arange(300), keep.numpy())
    assert float(logits.grad[0][dropped].abs().max()) == 0.0 and float(logits.grad[0][keep].abs().max()) > 0
    plain = compute_losses(out, [t], LossWeights())
    assert float(plain["category"].detach()) != pytest.approx(float(terms["category"].detach()), rel=1e-4)
