"""Matching-cost losses on hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.losses import BCELoss, HingeLoss, HybridLoss, bce_cost_loss, hinge_loss
from stereo_lightning.models import MCCNNAccurate, MCCNNFast, ResMatchHybrid


def _softplus(x: float) -> float:
    return math.log1p(math.exp(x))


def test_hinge_hand_computed() -> None:
    pos = {"similarity": torch.tensor([0.9, 0.1, 0.3])}
    neg = {"similarity": torch.tensor([0.5, 0.4, 0.3])}
    # max(0, 0.2 + s- - s+) = 0, 0.5, 0.2
    out = HingeLoss()(pos, neg)
    assert set(out) == {"loss", "hinge"}
    assert out["loss"].item() == pytest.approx((0.0 + 0.5 + 0.2) / 3)
    assert out["hinge"].item() == pytest.approx(out["loss"].item())
    assert HingeLoss(squared=True)(pos, neg)["loss"].item() == pytest.approx((0.25 + 0.04) / 3)
    assert HingeLoss(margin=0.0)(pos, neg)["loss"].item() == pytest.approx(0.3 / 3)
    assert hinge_loss(pos["similarity"], neg["similarity"], 1.0).item() == pytest.approx((0.6 + 1.3 + 1.0) / 3)


def test_bce_hand_computed() -> None:
    pos = {"logit": torch.tensor([0.0, 2.0])}
    neg = {"logit": torch.tensor([0.0, -1.0])}
    # positive pairs have target 0: -log(1 - σ(l)) = softplus(l); negatives target 1: -log σ(l) = softplus(-l)
    expected = (_softplus(0.0) + _softplus(2.0) + _softplus(0.0) + _softplus(1.0)) / 4
    out = BCELoss()(pos, neg)
    assert set(out) == {"loss", "bce"}
    assert out["loss"].item() == pytest.approx(expected, rel=1e-6)
    # stable for extreme logits (a naive log(sigmoid) would give inf)
    big = bce_cost_loss(torch.tensor([100.0]), torch.tensor([-100.0]))
    assert big.item() == pytest.approx(100.0, rel=1e-4)
    perfect = bce_cost_loss(torch.tensor([-50.0]), torch.tensor([50.0]))
    assert 0 <= perfect.item() < 1e-12


def test_hybrid_combines_terms() -> None:
    pos = {"similarity": torch.tensor([0.9, 0.1]), "logit": torch.tensor([0.0, 2.0])}
    neg = {"similarity": torch.tensor([0.5, 0.4]), "logit": torch.tensor([0.0, -1.0])}
    out = HybridLoss()(pos, neg)
    assert set(out) == {"loss", "bce", "hinge"}
    bce = (2 * _softplus(0.0) + _softplus(2.0) + _softplus(1.0)) / 4
    hinge = 0.5 / 2
    assert out["bce"].item() == pytest.approx(bce, rel=1e-6)
    assert out["hinge"].item() == pytest.approx(hinge)
    assert out["loss"].item() == pytest.approx(0.8 * bce + 0.2 * hinge, rel=1e-6)
    assert HybridLoss(alpha=0.0)(pos, neg)["loss"].item() == pytest.approx(hinge)
    assert HybridLoss(alpha=1.0)(pos, neg)["loss"].item() == pytest.approx(bce, rel=1e-6)
    with pytest.raises(InputError, match="alpha"):
        HybridLoss(alpha=1.5)


def test_missing_head_is_a_clear_error() -> None:
    torch.manual_seed(0)
    acc = MCCNNAccurate(num_features=4, fc_units=4)
    fast = MCCNNFast(num_features=4)
    patches = torch.randn(2, 1, 9, 9)
    with pytest.raises(ValueError, match="HingeLoss needs the 'similarity'"):
        HingeLoss()(acc(patches, patches), acc(patches, patches))
    with pytest.raises(ValueError, match="BCELoss needs the 'logit'"):
        BCELoss()(fast(patches, patches), fast(patches, patches))
    with pytest.raises(ValueError, match="HybridLoss needs the 'similarity'"):
        HybridLoss()(acc(patches, patches), acc(patches, patches))
    with pytest.raises(ValueError, match="differ"):
        HingeLoss()({"similarity": torch.zeros(2)}, {"similarity": torch.zeros(3)})
    with pytest.raises(TypeError, match="out_pos"):
        BCELoss()(torch.zeros(2), {"logit": torch.zeros(2)})


def test_gradients_push_costs_apart() -> None:
    torch.manual_seed(0)
    net = ResMatchHybrid(num_stacks=2, num_features=8, fc_units=8, fc_layers=2)
    left, pos, neg = (torch.randn(16, 1, 5, 5) for _ in range(3))
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    loss_fn = HybridLoss()
    first = None
    for _ in range(8):
        out_pos, out_neg = net.forward_triplet(left, pos, neg)
        loss = loss_fn(out_pos, out_neg)["loss"]
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first
    with torch.no_grad():
        out_pos, out_neg = net.forward_triplet(left, pos, neg)
    assert (net.pair_cost(out_pos) < net.pair_cost(out_neg)).float().mean() > 0.5
