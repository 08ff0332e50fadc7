"""Confidence evaluation and classic confidence measures against brute-force references."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.metrics import (
    ConfidenceROCAUC,
    SparsificationAUC,
    confidence_cur,
    confidence_lrd,
    confidence_measure,
    confidence_msm,
    confidence_nem,
    confidence_pkrn,
    confidence_prob,
    roc_auc,
    sparsification_auc,
    sparsification_auc_optimal,
    sparsification_curve,
)
from stereo_lightning.metrics.confidence import default_fractions


# ---------------------------------------------------------------------------------------------------------------------
# Sparsification
# ---------------------------------------------------------------------------------------------------------------------
def _brute_force_curve(conf: list[float], err: list[bool], fractions: list[float]) -> list[float]:
    """Expected error rate of the top-k pixels over *every* ordering consistent with decreasing confidence."""
    n = len(conf)
    orders = [o for o in itertools.permutations(range(n)) if all(conf[o[i]] >= conf[o[i + 1]] for i in range(n - 1))]
    rates = []
    for f in fractions:
        k = max(1, math.floor(f * n + 0.5))
        rates.append(float(np.mean([sum(err[i] for i in o[:k]) / k for o in orders])))
    return rates


@pytest.mark.parametrize("seed", range(4))
def test_sparsification_curve_matches_brute_force_with_ties(seed: int) -> None:
    rng = np.random.default_rng(seed)
    conf = rng.integers(0, 3, size=7).astype(float).tolist()  # many ties
    err = (rng.random(7) < 0.4).tolist()
    fractions = [0.1, 0.3, 0.5, 0.6, 0.8, 1.0]
    f, rates = sparsification_curve(torch.tensor(conf), torch.tensor(err), fractions)
    assert f.tolist() == pytest.approx(fractions)
    assert rates.tolist() == pytest.approx(_brute_force_curve(conf, err, fractions))


def test_sparsification_curve_is_order_independent_and_respects_valid() -> None:
    g = torch.Generator().manual_seed(0)
    conf = torch.randint(0, 20, (4, 50), generator=g).float()
    err = torch.rand(4, 50, generator=g) < 0.3
    valid = torch.rand(4, 50, generator=g) < 0.7
    _, a = sparsification_curve(conf, err, valid=valid)
    perm = torch.randperm(conf[valid].numel(), generator=g)
    _, b = sparsification_curve(conf[valid][perm], err[valid][perm])
    torch.testing.assert_close(a, b)
    assert a[-1].item() == pytest.approx(err[valid].float().mean().item())  # 100 % retained = overall error rate


def test_sparsification_oracle_and_random() -> None:
    n, eps = 20000, 0.07
    err = torch.zeros(n, dtype=torch.bool)
    err[torch.randperm(n, generator=torch.Generator().manual_seed(1))[: int(eps * n)]] = True
    optimum = sparsification_auc_optimal(eps).item()
    fine = torch.arange(1, 2001, dtype=torch.float64) / 2000
    oracle_fine = sparsification_auc(-err.double(), err, fractions=fine).item()
    assert oracle_fine == pytest.approx(optimum, abs=2e-5)
    oracle_default = sparsification_auc(-err.double(), err).item()
    assert abs(oracle_default - optimum) < 0.025 * eps
    random_conf = torch.rand(n, generator=torch.Generator().manual_seed(2))
    assert sparsification_auc(random_conf, err).item() == pytest.approx(eps, abs=0.01)
    worst = sparsification_auc(err.double(), err).item()  # wrong pixels first
    assert worst > sparsification_auc(random_conf, err).item() > oracle_default
    # a constant confidence is a single tie group: every fraction sees the overall rate
    assert sparsification_auc(torch.ones(n), err).item() == pytest.approx(eps, rel=1e-9)


def test_sparsification_auc_integration_rule() -> None:
    # the error rate equals the fraction: area over [0, 1] of p is 1/2 (trapezoid + first value down to 0)
    n = 1000
    conf = -torch.arange(n, dtype=torch.float64)  # pixel i is the (i+1)-th most confident
    err = torch.zeros(n, dtype=torch.bool)
    _, rates = sparsification_curve(conf, err, fractions=[0.5, 1.0])
    assert rates.tolist() == [0.0, 0.0]
    err[:] = True
    assert sparsification_auc(conf, err).item() == pytest.approx(1.0)
    assert sparsification_auc(conf, err, fractions=[0.25]).item() == pytest.approx(0.25)


def test_sparsification_auc_optimal_formula() -> None:
    assert sparsification_auc_optimal(0.0).item() == 0.0
    assert sparsification_auc_optimal(1.0).item() == 1.0
    assert sparsification_auc_optimal(0.5).item() == pytest.approx(0.5 + 0.5 * math.log(0.5))
    eps = torch.tensor([0.01, 0.03, 0.2])
    expected = eps.double() + (1 - eps.double()) * torch.log1p(-eps.double())
    torch.testing.assert_close(sparsification_auc_optimal(eps), expected)
    with pytest.raises(ValueError, match="`error_rate` must lie in"):
        sparsification_auc_optimal(1.5)


def test_sparsification_empty_and_errors() -> None:
    f, rates = sparsification_curve(torch.ones(3), torch.zeros(3, dtype=torch.bool), valid=torch.zeros(3, dtype=bool))
    assert f.numel() == 20 and torch.isnan(rates).all()
    assert torch.isnan(sparsification_auc(torch.ones(0), torch.zeros(0, dtype=torch.bool)))
    with pytest.raises(ValueError, match="different shapes"):
        sparsification_curve(torch.ones(3), torch.zeros(4, dtype=torch.bool))
    with pytest.raises(TypeError, match="`error_mask` must be a bool"):
        sparsification_curve(torch.ones(3), torch.zeros(3))
    with pytest.raises(ValueError, match="contains NaN"):
        sparsification_curve(torch.tensor([1.0, float("nan")]), torch.zeros(2, dtype=torch.bool))
    with pytest.raises(ValueError, match="strictly increasing values in"):
        sparsification_curve(torch.ones(3), torch.zeros(3, dtype=torch.bool), fractions=[0.5, 0.2])
    with pytest.raises(ValueError, match="strictly increasing values in"):
        sparsification_curve(torch.ones(3), torch.zeros(3, dtype=torch.bool), fractions=[0.0, 1.0])
    assert default_fractions().tolist() == pytest.approx([0.05 * i for i in range(1, 21)])
    with pytest.raises(InputError, match="`step` must divide 1"):
        default_fractions(0.3)


# ---------------------------------------------------------------------------------------------------------------------
# ROC-AUC
# ---------------------------------------------------------------------------------------------------------------------
def _pairwise_auc(conf: np.ndarray, pos: np.ndarray) -> float:
    p, n = conf[pos], conf[~pos]
    wins = (p[:, None] > n[None, :]).sum() + 0.5 * (p[:, None] == n[None, :]).sum()
    return float(wins / (p.size * n.size))


@pytest.mark.parametrize("seed", range(5))
def test_roc_auc_matches_pairwise_count_with_ties(seed: int) -> None:
    rng = np.random.default_rng(seed)
    conf = rng.integers(0, 6, size=(3, 20)).astype(np.float32)  # heavy ties
    pos = rng.random((3, 20)) < 0.6
    expected = _pairwise_auc(conf.ravel(), pos.ravel())
    assert roc_auc(torch.from_numpy(conf), torch.from_numpy(pos)).item() == pytest.approx(expected, abs=1e-12)
    valid = rng.random((3, 20)) < 0.8
    expected_valid = _pairwise_auc(conf[valid], pos[valid])
    got = roc_auc(torch.from_numpy(conf), torch.from_numpy(pos), torch.from_numpy(valid)).item()
    assert got == pytest.approx(expected_valid, abs=1e-12)


def test_roc_auc_extremes() -> None:
    correct = torch.tensor([True, True, False, False, True])
    assert roc_auc(correct.double(), correct).item() == 1.0
    assert roc_auc(-correct.double(), correct).item() == 0.0
    assert roc_auc(torch.zeros(5), correct).item() == 0.5
    assert torch.isnan(roc_auc(torch.rand(4), torch.ones(4, dtype=torch.bool)))
    assert torch.isnan(roc_auc(torch.rand(4), torch.zeros(4, dtype=torch.bool)))
    assert torch.isnan(roc_auc(torch.rand(0), torch.zeros(0, dtype=torch.bool)))


# ---------------------------------------------------------------------------------------------------------------------
# Cost-volume measures vs per-pixel loops
# ---------------------------------------------------------------------------------------------------------------------
def _volume(seed: int, b: int = 2, d: int = 7, h: int = 3, w: int = 6) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, d, h, w, generator=g) * 4 - 1).round(decimals=1)  # negative values and ties


def _local_minima(c: list[float]) -> list[int]:
    n = len(c)
    out = []
    for k in range(n):
        left = c[k - 1] if k > 0 else math.inf
        right = c[k + 1] if k < n - 1 else math.inf
        if c[k] < left and c[k] <= right:
            out.append(k)
    return out


def _loop_reference(cost: torch.Tensor, cost_right: torch.Tensor, eps: float) -> dict[str, np.ndarray]:
    b, nd, h, w = cost.shape
    out = {k: np.zeros((b, 1, h, w)) for k in ("msm", "cur", "pkrn", "nem", "lrd")}
    for i in range(b):
        vol = cost[i].double().numpy()
        lo, hi = vol.min(), vol.max()
        span = hi - lo if hi > lo else 1.0
        for y in range(h):
            for x in range(w):
                c = vol[:, y, x].tolist()
                d1 = int(np.argmin(c))
                c1 = c[d1]
                others = [c[k] for k in _local_minima(c) if k != d1]
                c2 = min(others) if others else max(c)
                out["msm"][i, 0, y, x] = -c1
                lower = c[d1 - 1] if d1 > 0 else c[d1 + 1]
                upper = c[d1 + 1] if d1 < nd - 1 else c[d1 - 1]
                out["cur"][i, 0, y, x] = lower - 2 * c1 + upper
                shift = eps * span - lo
                out["pkrn"][i, 0, y, x] = (c2 + shift) / (c1 + shift)
                p = np.exp(-np.array(c)) / np.exp(-np.array(c)).sum()
                out["nem"][i, 0, y, x] = float((p * np.log(p)).sum())
                if x - d1 < 0:
                    out["lrd"][i, 0, y, x] = 0.0
                else:
                    right_min = float(cost_right[i, :, y, x - d1].double().min())
                    out["lrd"][i, 0, y, x] = (c2 - c1) / (abs(c1 - right_min) + eps * span)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_confidence_measures_match_loop_reference(seed: int) -> None:
    cost, cost_right = _volume(seed), _volume(seed + 100)
    ref = _loop_reference(cost, cost_right, eps=1e-2)
    got = {
        "msm": confidence_msm(cost),
        "cur": confidence_cur(cost),
        "pkrn": confidence_pkrn(cost),
        "nem": confidence_nem(cost),
        "lrd": confidence_lrd(cost, cost_right),
    }
    for name, value in got.items():
        assert value.shape == (2, 1, 3, 6), name
        np.testing.assert_allclose(value.double().numpy(), ref[name], rtol=1e-4, atol=1e-5, err_msg=name)
        dispatched = confidence_measure(name, cost, cost_right=cost_right)  # type: ignore[arg-type]
        torch.testing.assert_close(dispatched, value)


def test_second_local_minimum_examples() -> None:
    # valleys at 1 (cost 1) and 3 (cost 2): c2 = 2, not the neighbour value 4
    cost = torch.tensor([5.0, 1.0, 4.0, 2.0, 6.0]).view(1, 5, 1, 1)
    lo, span = 1.0, 5.0
    assert confidence_pkrn(cost, eps=0.1).item() == pytest.approx((2 - lo + 0.1 * span) / (1 - lo + 0.1 * span))
    # a single valley: c2 falls back to the maximum
    mono = torch.tensor([0.0, 1.0, 2.0, 3.0]).view(1, 4, 1, 1)
    assert confidence_pkrn(mono, eps=0.5).item() == pytest.approx((3 + 1.5) / (0 + 1.5))
    # a flat plateau holding the minimum counts once: the other valley decides
    plateau = torch.tensor([3.0, 1.0, 1.0, 1.0, 2.0, 1.5, 4.0]).view(1, 7, 1, 1)
    assert confidence_pkrn(plateau, eps=1.0).item() == pytest.approx((1.5 - 1 + 3) / (0 + 3))
    # CUR mirrors the missing neighbour at the range ends; D = 1 gives 0
    edge = torch.tensor([0.0, 2.0, 5.0]).view(1, 3, 1, 1)
    assert confidence_cur(edge).item() == pytest.approx(4.0)
    assert confidence_cur(torch.zeros(1, 1, 2, 2)).abs().sum().item() == 0.0


def test_measures_with_given_disparity() -> None:
    cost = _volume(5)
    disp = torch.full((2, 1, 3, 6), 2.4)  # rounds to 2
    torch.testing.assert_close(confidence_msm(cost, disp), -cost[:, 2:3])
    c = cost.double()
    torch.testing.assert_close(confidence_cur(cost, disp[:, 0]), (c[:, 1:2] - 2 * c[:, 2:3] + c[:, 3:4]).float())
    lrd = confidence_lrd(cost, _volume(6), disp)
    assert torch.all(lrd[..., :2] == 0)  # x - 2 < 0: no right pixel
    with pytest.raises(ValueError, match="`disp` has holes"):
        confidence_msm(cost, torch.full((2, 1, 3, 6), float("nan")))
    with pytest.raises(ValueError, match=r"`disp` .* does not match the cost volume"):
        confidence_msm(cost, torch.zeros(2, 1, 3, 5))


def test_pkrn_is_invariant_to_positive_affine_cost_changes() -> None:
    cost = _volume(8)
    torch.testing.assert_close(confidence_pkrn(cost), confidence_pkrn(3.0 * cost - 7.0), rtol=1e-4, atol=1e-5)
    assert torch.isfinite(confidence_pkrn(cost)).all() and (confidence_pkrn(cost) >= 1 - 1e-6).all()


def test_nem_and_prob_limits() -> None:
    uniform = torch.zeros(1, 8, 2, 2)
    torch.testing.assert_close(confidence_nem(uniform), torch.full((1, 1, 2, 2), -math.log(8)))
    peaked = torch.full((1, 8, 1, 1), 100.0)
    peaked[0, 3] = 0.0
    assert confidence_nem(peaked).item() == pytest.approx(0.0, abs=1e-6)
    torch.testing.assert_close(confidence_prob(uniform), torch.full((1, 1, 2, 2), 1 / 8))
    assert confidence_prob(-peaked).item() == pytest.approx(1.0)


def test_measure_errors() -> None:
    with pytest.raises(ValueError, match=r"`cost` must be a \(B,D,H,W\) cost volume"):
        confidence_msm(torch.zeros(3, 4, 5))
    with pytest.raises(ValueError, match=r"`cost` .* and `cost_right` .* have different shapes"):
        confidence_lrd(torch.zeros(1, 4, 2, 2), torch.zeros(1, 3, 2, 2))
    with pytest.raises(ValueError, match="'lrd' needs `cost_right`"):
        confidence_measure("lrd", torch.zeros(1, 4, 2, 2))
    with pytest.raises(InputError, match="unknown measure"):
        confidence_measure("foo", torch.zeros(1, 4, 2, 2))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`eps` must be positive"):
        confidence_pkrn(torch.zeros(1, 4, 2, 2), eps=0.0)


# ---------------------------------------------------------------------------------------------------------------------
# Metric classes
# ---------------------------------------------------------------------------------------------------------------------
def _eval_batch(seed: int, b: int = 3) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(b, 1, 8, 10, generator=g) * 40 + 1
    target[torch.rand(b, 1, 8, 10, generator=g) < 0.2] = 0.0
    noise = torch.randn(b, 1, 8, 10, generator=g) * 3
    pred = target + noise
    conf = -noise.abs() + 0.5 * torch.randn(b, 1, 8, 10, generator=g)  # informative but imperfect
    return conf, pred, target


def test_sparsification_metric_averages_per_image() -> None:
    conf, pred, target = _eval_batch(0)
    target[1] = 0.0  # no ground truth: skipped
    metric = SparsificationAUC(threshold=3.0)
    metric.update(conf, pred, target)
    expected, optimal = [], []
    for i in (0, 2):
        valid = target[i] > 0
        err = (pred[i] - target[i]).abs() > 3.0
        expected.append(sparsification_auc(conf[i], err, valid=valid).item())
        optimal.append(sparsification_auc_optimal(err[valid].double().mean()).item())
    assert metric.compute().item() == pytest.approx(np.mean(expected), rel=1e-6)
    assert metric.compute_optimal().item() == pytest.approx(np.mean(optimal), rel=1e-6)
    assert metric.compute_optimal().item() < metric.compute().item()


def test_roc_metric_skips_single_class_images_and_merges() -> None:
    conf, pred, target = _eval_batch(1, b=4)
    pred[2] = target[2]  # every pixel correct: no ROC curve
    full = ConfidenceROCAUC(threshold=2.0)
    full.update(conf, pred, target)
    expected = []
    for i in (0, 1, 3):
        valid = target[i] > 0
        expected.append(roc_auc(conf[i], (pred[i] - target[i]).abs() <= 2.0, valid).item())
    assert full.compute().item() == pytest.approx(np.mean(expected), rel=1e-6)
    assert 0.5 < full.compute().item() < 1.0
    a, b = ConfidenceROCAUC(threshold=2.0), ConfidenceROCAUC(threshold=2.0)
    a.update(conf[:2], pred[:2], target[:2])
    b.update(conf[2:], pred[2:], target[2:])
    a.merge_state(b)
    torch.testing.assert_close(a.compute(), full.compute())


def test_confidence_metric_holes_are_wrong_and_shapes_checked() -> None:
    conf = torch.tensor([[[3.0, 2.0, 1.0, 0.0]]])
    target = torch.tensor([[[5.0, 5.0, 5.0, 5.0]]])
    pred = torch.tensor([[[5.0, 5.0, float("nan"), 20.0]]])  # the two least confident are a hole and an outlier
    roc = ConfidenceROCAUC()
    roc.update(conf, pred, target)
    assert roc.compute().item() == 1.0
    sp = SparsificationAUC(fractions=[0.5, 1.0])
    sp.update(conf, pred, target)
    assert sp.compute().item() == pytest.approx(0.5 * 0.0 + 0.5 * (0.0 + 0.5) / 2)
    with pytest.raises(ValueError, match=r"`confidence` .* does not match `pred`"):
        roc.update(torch.zeros(1, 1, 3), pred, target)
    with pytest.raises(InputError, match="`threshold` must be a non-negative"):
        SparsificationAUC(threshold=-1.0)
    assert SparsificationAUC.higher_is_better is False and ConfidenceROCAUC.higher_is_better is True
    empty = SparsificationAUC()
    empty.update(conf, pred, torch.zeros_like(target))
    assert torch.isnan(empty.compute())
