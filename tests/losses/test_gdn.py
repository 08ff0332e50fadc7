"""Reflective GDN loss: weighted NLL against plain loops (code and paper weights, borders), labels, totals."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor

from stereo_lightning.errors import InputError
from stereo_lightning.losses.gdn import (
    CODE_TARGET_WEIGHTS,
    PAPER_RING_WEIGHTS,
    ReflectiveLoss,
    reflective_labels,
    weighted_nll,
)

D = 12
# interior values, exact integers, and both borders (k - 2 < 0, k + 3 >= D)
TARGETS = [0.0, 0.3, 1.0, 1.7, 2.5, 5.0, 5.99, D - 3.5, D - 2.0, D - 1.2, D - 0.01]


def loop_code_nll(log_prob: Tensor, target: Tensor, weights: tuple[float, ...] = CODE_TARGET_WEIGHTS) -> Tensor:
    """The reference criterion written as a loop: weights / sum on classes floor(y)-h+1 ... floor(y)+h."""
    total, half, norm = 0.0, len(weights) // 2, sum(weights)
    for b in range(log_prob.shape[0]):
        k = math.floor(float(target[b]))
        for j, w in enumerate(weights):
            cls = k - half + 1 + j
            if 0 <= cls < log_prob.shape[1]:
                total -= w / norm * float(log_prob[b, cls])
    return torch.tensor(total / log_prob.shape[0])


def loop_paper_nll(log_prob: Tensor, target: Tensor, rings: tuple[float, ...] = PAPER_RING_WEIGHTS) -> Tensor:
    """The paper's rings as a loop over every class: λ_r where r - 1 < |i - y| <= r (r = 1 includes 0)."""
    total = 0.0
    for b in range(log_prob.shape[0]):
        y = float(target[b])
        for i in range(log_prob.shape[1]):
            dist = abs(i - y)
            for r, lam in enumerate(rings, start=1):
                if (dist <= 1 if r == 1 else r - 1 < dist <= r):
                    total -= lam * float(log_prob[b, i])
    return torch.tensor(total / log_prob.shape[0])


def random_log_prob(batch: int, seed: int = 0) -> Tensor:
    g = torch.Generator().manual_seed(seed)
    return F.log_softmax(torch.randn(batch, D, generator=g, dtype=torch.float64), dim=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_code_weights_match_loop(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    target = torch.cat([torch.tensor(TARGETS), torch.rand(20, generator=g) * (D - 1e-3)]).double()
    log_prob = random_log_prob(len(target), seed)
    torch.testing.assert_close(weighted_nll(log_prob, target), loop_code_nll(log_prob, target).float())
    custom = (1.0, 2.0, 3.0, 3.0, 2.0, 1.0, 0.5, 0.5)
    torch.testing.assert_close(weighted_nll(log_prob, target, custom), loop_code_nll(log_prob, target, custom).float())
    torch.testing.assert_close(weighted_nll(log_prob, target, [1, 4, 10, 10, 4, 1]), weighted_nll(log_prob, target))


@pytest.mark.parametrize("seed", [0, 1])
def test_paper_rings_match_loop(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    target = torch.cat([torch.tensor(TARGETS), torch.rand(20, generator=g) * (D - 1e-3)]).double()
    log_prob = random_log_prob(len(target), seed)
    torch.testing.assert_close(weighted_nll(log_prob, target, "paper"), loop_paper_nll(log_prob, target).float())
    rings = (0.5, 0.3, 0.15, 0.05)
    torch.testing.assert_close(weighted_nll(log_prob, target, "paper", rings),
                               loop_paper_nll(log_prob, target, rings).float())


def test_code_weights_at_the_borders_are_clipped_not_renormalised() -> None:
    log_prob = torch.zeros(3, D)
    log_prob[:, 0], log_prob[:, D - 1] = -1.0, -2.0
    target = torch.tensor([0.4, D - 0.5, 5.2])
    # y = 0.4: classes -2, -1 dropped; class 0 has weight 10/30. y = D - 0.5: classes D, D + 1 dropped, D - 1 has 10/30.
    loss = weighted_nll(log_prob, target)
    torch.testing.assert_close(loss, torch.tensor((10 / 30 * 1 + 10 / 30 * 2 + 0.0) / 3))


def test_nll_gradient_is_minus_weight_over_batch() -> None:
    log_prob = random_log_prob(2).float().requires_grad_()
    weighted_nll(log_prob, torch.tensor([4.5, 0.2])).backward()
    expected = torch.zeros(2, D)
    expected[0, 2:8] = torch.tensor(CODE_TARGET_WEIGHTS) / 30
    expected[1, 0:4] = torch.tensor(CODE_TARGET_WEIGHTS[2:]) / 30
    torch.testing.assert_close(log_prob.grad, -expected / 2)


def test_reflective_labels() -> None:
    log_prob = torch.full((5, D), -10.0)
    argmax = torch.tensor([3, 3, 3, 7, 0])
    log_prob[torch.arange(5), argmax] = 0.0
    target = torch.tensor([3.9, 4.01, 2.0, 9.5, 0.0])
    torch.testing.assert_close(reflective_labels(log_prob, target), torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0]))
    torch.testing.assert_close(reflective_labels(log_prob, target, threshold=3.0), torch.ones(5))
    grad_input = log_prob.clone().requires_grad_()
    assert not reflective_labels(grad_input, target).requires_grad


def test_total_terms_and_logged_rates() -> None:
    g = torch.Generator().manual_seed(0)
    batch = 40
    scores = torch.randn(batch, D, generator=g, requires_grad=True)
    logit = torch.randn(batch, generator=g, requires_grad=True)
    target = torch.rand(batch, generator=g) * (D - 1)
    outputs = {"log_prob": F.log_softmax(scores, 1), "confidence_logit": logit}
    out = ReflectiveLoss()(outputs, target)
    assert set(out) == {"loss", "nll", "bce", "label_rate", "accuracy_1px", "accuracy_3px"}
    error = (scores.argmax(1).float() - target).abs()
    label = (error <= 1).float()
    bce = -(label * torch.log(torch.sigmoid(logit)) + (1 - label) * torch.log(1 - torch.sigmoid(logit))).mean()
    torch.testing.assert_close(out["bce"], bce.detach())
    torch.testing.assert_close(out["nll"], weighted_nll(outputs["log_prob"], target).detach())
    torch.testing.assert_close(out["loss"], 0.85 * out["nll"] + 0.15 * out["bce"])
    torch.testing.assert_close(out["label_rate"], label.mean())
    torch.testing.assert_close(out["accuracy_1px"], label.mean())
    torch.testing.assert_close(out["accuracy_3px"], (error <= 3).float().mean())
    assert out["loss"].requires_grad and not out["nll"].requires_grad
    out["loss"].backward()
    assert scores.grad is not None and logit.grad is not None
    # the label threshold option changes only the BCE target
    wide = ReflectiveLoss(label_threshold=3.0, target_weights="paper")(outputs, target)
    torch.testing.assert_close(wide["label_rate"], (error <= 3).float().mean())
    torch.testing.assert_close(wide["nll"], weighted_nll(outputs["log_prob"], target, "paper").detach())


def test_invalid_inputs() -> None:
    loss = ReflectiveLoss()
    outputs = {"log_prob": torch.zeros(2, D), "confidence_logit": torch.zeros(2)}
    with pytest.raises(ValueError, match=r"\[0, D=12\)"):
        loss(outputs, torch.tensor([1.0, 12.0]))
    with pytest.raises(ValueError, match="lacks"):
        loss({"log_prob": torch.zeros(2, D)}, torch.zeros(2))
    with pytest.raises(ValueError, match=r"target must be \(B,\)"):
        loss(outputs, torch.zeros(3))
    with pytest.raises(TypeError, match="floating point"):
        loss(outputs, torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="even"):
        ReflectiveLoss(target_weights=[1, 2, 3])
    with pytest.raises(InputError, match="target_weights"):
        ReflectiveLoss(target_weights="rings")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- calibration
# (the calibration helpers of the reflective confidence; metrics/calibration.py)
def test_calibration_bins_against_loop() -> None:
    from stereo_lightning.metrics.calibration import (
        CalibrationBins,
        calibration_bins,
        expected_calibration_error,
        reliability_diagram,
    )

    g = torch.Generator().manual_seed(0)
    conf = torch.rand(500, generator=g)
    conf[:3] = torch.tensor([0.0, 1.0, 0.5])
    correct = torch.rand(500, generator=g) < conf
    bins = calibration_bins(conf, correct, 5)
    for m in range(5):
        members = [i for i in range(500) if min(int(float(conf[i]) * 5), 4) == m]
        assert bins["count"][m] == len(members)
        assert bins["correct"][m] == sum(bool(correct[i]) for i in members)
        torch.testing.assert_close(bins["confidence"][m], torch.tensor(sum(float(conf[i]) for i in members),
                                                                       dtype=torch.float64))
    diagram = reliability_diagram(bins)
    torch.testing.assert_close(diagram["edges"], torch.linspace(0, 1, 6, dtype=torch.float64))
    ece = sum(float(bins["count"][m]) / 500 * abs(float(diagram["accuracy"][m] - diagram["mean_confidence"][m]))
              for m in range(5))
    torch.testing.assert_close(expected_calibration_error(bins), torch.tensor(ece, dtype=torch.float64))
    metric = CalibrationBins(5)
    metric.update(conf[:200], correct[:200])
    metric.update(conf[200:], correct[200:])
    out = metric.compute()
    torch.testing.assert_close(out["count"], bins["count"])
    torch.testing.assert_close(out["ece"], torch.tensor(ece, dtype=torch.float64))
    empty = reliability_diagram(calibration_bins(torch.tensor([0.05]), torch.tensor([True]), 4))
    assert torch.isnan(empty["accuracy"][1:]).all() and empty["accuracy"][0] == 1
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        calibration_bins(torch.tensor([1.5]), torch.tensor([True]))
