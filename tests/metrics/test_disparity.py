"""Disparity metrics: functional vs torchmetrics classes vs a NumPy reference."""

from __future__ import annotations

import doctest
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.metrics import (
    BadPixelRate,
    D1Error,
    Density,
    EndPointError,
    bad_pixel_rate,
    bad_pixel_rate_per_image,
    d1_error,
    d1_error_per_image,
    density,
    density_per_image,
    end_point_error,
    end_point_error_per_image,
)
from stereo_lightning.metrics import disparity as disparity_module
from stereo_lightning.metrics import functional as functional_module

NAN = float("nan")
INF = float("inf")

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.gpu)]  # the gpu case is skipped without CUDA (conftest)


# ---------------------------------------------------------------------------------------------------------------------
# NumPy reference (written from the definitions, independently of the implementation)
# ---------------------------------------------------------------------------------------------------------------------
def _ref_per_image(kind: str, pred: np.ndarray, target: np.ndarray, valid: np.ndarray, **kw: float) -> np.ndarray:
    out = []
    for p, t, v in zip(pred, target, valid, strict=True):
        v = v & np.isfinite(t)
        hole = ~np.isfinite(p) | (p < 0)
        if kind == "density":
            num, den = np.sum(v & ~hole), np.sum(v)
        elif kind == "epe":
            m = v & ~hole
            num, den = np.abs(p[m] - t[m]).sum(), m.sum()
        else:
            with np.errstate(invalid="ignore"):
                e = np.abs(p - t)
                if kind == "bad":
                    wrong = hole | (e > kw["threshold"])
                else:  # d1
                    wrong = hole | ((e > 3.0) & (e > 0.05 * np.abs(t)))
            num, den = np.sum(wrong & v), np.sum(v)
        out.append(num / den if den > 0 else np.nan)
    return np.array(out, dtype=np.float64)


def _ref_pixels(kind: str, pred: np.ndarray, target: np.ndarray, valid: np.ndarray, **kw: float) -> float:
    """Pool all pixels: treat the batch as one image."""
    return float(_ref_per_image(kind, pred.reshape(1, -1), target.reshape(1, -1), valid.reshape(1, -1), **kw)[0])


def _random_batch(seed: int, b: int = 4, h: int = 7, w: int = 9) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(b, 1, h, w, generator=g) * 60
    target[torch.rand(b, 1, h, w, generator=g) < 0.3] = 0.0  # no ground truth
    pred = target + torch.randn(b, 1, h, w, generator=g) * 4
    u = torch.rand(b, 1, h, w, generator=g)
    pred[u < 0.05] = NAN
    pred[(u >= 0.05) & (u < 0.08)] = INF
    pred[(u >= 0.08) & (u < 0.11)] = -1.0
    return pred, target, target[:, 0] > 0


FUNCS = {
    "bad": (bad_pixel_rate, bad_pixel_rate_per_image, {"threshold": 3.0}),
    "d1": (d1_error, d1_error_per_image, {}),
    "epe": (end_point_error, end_point_error_per_image, {}),
}


@pytest.mark.parametrize("kind", ["bad", "d1", "epe"])
@pytest.mark.parametrize("seed", [0, 1])
def test_functional_matches_numpy_reference(kind: str, seed: int) -> None:
    pred, target, valid = _random_batch(seed)
    fn, fn_per_image, kw = FUNCS[kind]
    p, t, v = pred[:, 0].numpy(), target[:, 0].numpy(), valid.numpy()
    ref = _ref_per_image(kind, p, t, v, threshold=3.0)
    np.testing.assert_allclose(fn_per_image(pred, target, valid, **kw).numpy(), ref, rtol=1e-6)
    np.testing.assert_allclose(float(fn(pred, target, valid, **kw)), np.nanmean(ref), rtol=1e-5)
    np.testing.assert_allclose(
        float(fn(pred, target, valid, reduction="pixels", **kw)), _ref_pixels(kind, p, t, v, threshold=3.0), rtol=1e-5
    )


def test_density_matches_reference() -> None:
    pred, target, valid = _random_batch(3)
    ref = _ref_per_image("density", pred[:, 0].numpy(), target[:, 0].numpy(), valid.numpy())
    np.testing.assert_allclose(density_per_image(pred, valid).numpy(), ref)
    all_pixels = np.ones_like(valid.numpy())
    ref_all = _ref_per_image("density", pred[:, 0].numpy(), target[:, 0].numpy(), all_pixels)
    np.testing.assert_allclose(float(density(pred)), ref_all.mean(), rtol=1e-6)


@pytest.mark.parametrize("threshold", [1.0, 2.0, 3.0, 5.0])
def test_bad_pixel_threshold_sweep(threshold: float) -> None:
    pred, target, valid = _random_batch(7)
    ref = _ref_per_image("bad", pred[:, 0].numpy(), target[:, 0].numpy(), valid.numpy(), threshold=threshold)
    np.testing.assert_allclose(bad_pixel_rate_per_image(pred, target, valid, threshold).numpy(), ref, rtol=1e-6)


def test_hand_computed_values_and_strict_threshold() -> None:
    target = torch.tensor([[[10.0, 10.0, 10.0, 10.0, 10.0, 0.0]]])
    pred = torch.tensor([[[13.0, 13.5, NAN, -1.0, 10.0, 99.0]]])  # |e| = 3 (not bad), 3.5, hole, hole, 0, no GT
    assert float(bad_pixel_rate(pred, target)) == pytest.approx(3 / 5)
    assert float(density(pred, target > 0)) == pytest.approx(3 / 5)
    assert float(end_point_error(pred, target)) == pytest.approx((3.0 + 3.5 + 0.0) / 3)


def test_d1_requires_both_absolute_and_relative_error() -> None:
    target = torch.tensor([[[100.0, 10.0, 50.0]]])
    pred = torch.tensor([[[104.0, 14.0, 52.9]]])  # 4 px = 4 % (inlier); 4 px = 40 % (outlier); 2.9 px (inlier)
    assert d1_error_per_image(pred, target).tolist() == pytest.approx([1 / 3])
    assert float(bad_pixel_rate(pred, target, threshold=3.0)) == pytest.approx(2 / 3)
    assert float(d1_error(pred, target, rel_threshold=0.0)) == pytest.approx(2 / 3)


def test_images_vs_pixels_reduction() -> None:
    # image 0: one valid pixel, wrong (rate 1); image 1: three valid pixels, all right (rate 0)
    target = torch.tensor([[[5.0, 0.0, 0.0, 0.0]], [[5.0, 5.0, 5.0, 0.0]]])
    pred = torch.tensor([[[50.0, 0.0, 0.0, 0.0]], [[5.0, 5.0, 5.0, 0.0]]])
    assert float(bad_pixel_rate(pred, target, reduction="images")) == pytest.approx(0.5)
    assert float(bad_pixel_rate(pred, target, reduction="pixels")) == pytest.approx(0.25)
    m_img, m_pix = BadPixelRate(reduction="images"), BadPixelRate(reduction="pixels")
    m_img.update(pred, target)
    m_pix.update(pred, target)
    assert float(m_img.compute()) == pytest.approx(0.5)
    assert float(m_pix.compute()) == pytest.approx(0.25)
    assert float(EndPointError(reduction="pixels")(pred, target)) == pytest.approx(45.0 / 4)
    assert float(EndPointError(reduction="images")(pred, target)) == pytest.approx(45.0 / 2)


@pytest.mark.filterwarnings("ignore:The ``compute`` method of metric")
def test_empty_masks_are_nan_and_skipped() -> None:
    pred = torch.full((2, 1, 3, 3), 4.0)
    target = torch.full((2, 1, 3, 3), 4.0)
    target[0] = 0.0  # image 0 has no ground truth
    pred[1, 0, 0, 0] = 20.0
    per_image = bad_pixel_rate_per_image(pred, target)
    assert torch.isnan(per_image[0]) and per_image[1].item() == pytest.approx(1 / 9)
    assert float(bad_pixel_rate(pred, target)) == pytest.approx(1 / 9)  # the empty image is skipped
    assert torch.isnan(bad_pixel_rate(pred[:1], target[:1]))
    assert torch.isnan(bad_pixel_rate(pred[:1], target[:1], reduction="pixels"))
    assert torch.isnan(end_point_error(torch.full((1, 2, 2), NAN), torch.ones(1, 2, 2)))  # only holes: EPE undefined
    for metric in (BadPixelRate(), EndPointError(), D1Error(reduction="pixels"), Density()):
        assert torch.isnan(metric.compute())  # nothing accumulated
    metric = BadPixelRate()
    metric.update(pred[:1], target[:1])
    assert torch.isnan(metric.compute())
    metric.update(pred[1:], target[1:])
    assert float(metric.compute()) == pytest.approx(1 / 9)


def test_valid_mask_overrides_target_zero_rule_but_not_nonfinite_targets() -> None:
    target = torch.tensor([[[0.0, 2.0, INF, NAN]]])
    pred = torch.tensor([[[10.0, 2.0, 1.0, 1.0]]])
    valid = torch.ones(1, 1, 4, dtype=torch.bool)
    # a zero target is used when the mask says so; inf/NaN targets never count
    assert float(bad_pixel_rate(pred, target, valid)) == pytest.approx(1 / 2)
    assert float(bad_pixel_rate(pred, target)) == pytest.approx(0.0)


def test_channel_axis_is_optional() -> None:
    pred, target, valid = _random_batch(11)
    a = bad_pixel_rate_per_image(pred, target, valid)
    b = bad_pixel_rate_per_image(pred[:, 0], target[:, 0], valid.unsqueeze(1))
    torch.testing.assert_close(a, b)
    metric = D1Error()
    metric.update(pred[:, 0], target, valid)
    assert float(metric.compute()) == pytest.approx(float(d1_error(pred, target, valid)))


@pytest.mark.parametrize("reduction", ["images", "pixels"])
@pytest.mark.parametrize(
    ("metric_cls", "fn", "kw"),
    [
        (BadPixelRate, bad_pixel_rate, {"threshold": 2.0}),
        (D1Error, d1_error, {}),
        (EndPointError, end_point_error, {}),
    ],
)
def test_metric_accumulates_like_functional_on_concatenation(metric_cls, fn, kw, reduction: str) -> None:
    batches = [_random_batch(s, b=b) for s, b in [(20, 3), (21, 1), (22, 2)]]
    metric = metric_cls(reduction=reduction, **kw)
    for pred, target, valid in batches:
        metric.update(pred, target, valid)
    pred, target, valid = (torch.cat(x) for x in zip(*batches, strict=True))
    expected = fn(pred, target, valid, reduction=reduction, **kw)
    torch.testing.assert_close(metric.compute(), expected, rtol=1e-6, atol=1e-7)


def test_density_metric_matches_functional() -> None:
    pred, _, valid = _random_batch(5)
    metric = Density()
    metric.update(pred[:2], valid[:2])
    metric.update(pred[2:], valid[2:])
    torch.testing.assert_close(metric.compute(), density(pred, valid))


@pytest.mark.filterwarnings("ignore:The ``compute`` method of metric")
@pytest.mark.parametrize("reduction", ["images", "pixels"])
def test_ddp_style_merge(reduction: str) -> None:
    (p1, t1, v1), (p2, t2, v2) = _random_batch(30), _random_batch(31, b=2)
    full = BadPixelRate(reduction=reduction)
    full.update(p1, t1, v1)
    full.update(p2, t2, v2)
    rank0, rank1 = BadPixelRate(reduction=reduction), BadPixelRate(reduction=reduction)
    rank0.update(p1, t1, v1)
    rank1.update(p2, t2, v2)
    assert not torch.isnan(rank0.compute())  # a cached value must not survive the merge
    rank0.merge_state(rank1)
    torch.testing.assert_close(rank0.compute(), full.compute())
    # what dist_reduce_fx="sum" does across processes: add every state
    a, b = BadPixelRate(reduction=reduction), BadPixelRate(reduction=reduction)
    a.update(p1, t1, v1)
    b.update(p2, t2, v2)
    summed = {k: a.metric_state[k] + b.metric_state[k] for k in a.metric_state}
    c = BadPixelRate(reduction=reduction)
    c.merge_state(summed)
    torch.testing.assert_close(c.compute(), full.compute())
    assert all(full._reductions[k] is not None for k in full._defaults)


@pytest.mark.filterwarnings("ignore:The ``compute`` method of metric")
def test_forward_returns_batch_value_and_accumulates() -> None:
    (p1, t1, v1), (p2, t2, v2) = _random_batch(40), _random_batch(41)
    metric = EndPointError()
    batch_value = metric(p1, t1, v1)
    torch.testing.assert_close(batch_value, end_point_error(p1, t1, v1))
    metric(p2, t2, v2)
    expected = end_point_error(torch.cat([p1, p2]), torch.cat([t1, t2]), torch.cat([v1, v2]))
    torch.testing.assert_close(metric.compute(), expected)
    metric.reset()
    assert torch.isnan(metric.compute())


def test_counts_are_exact_beyond_float32() -> None:
    metric = BadPixelRate(reduction="pixels")
    big = 2**25 + 1  # not representable in float32
    state = {
        "numerator": torch.tensor(1.0, dtype=torch.float64),
        "denominator": torch.tensor(big),
        "ratio_sum": torch.tensor(0.0, dtype=torch.float64),
        "num_images": torch.tensor(0),
    }
    metric.merge_state(state)
    metric.update(torch.tensor([[[9.0]]]), torch.tensor([[[1.0]]]))  # one more wrong pixel
    assert metric.metric_state["denominator"].item() == big + 1
    assert metric.metric_state["numerator"].item() == 2.0


def test_metric_flags() -> None:
    assert BadPixelRate.higher_is_better is False and D1Error.higher_is_better is False
    assert EndPointError.higher_is_better is False and Density.higher_is_better is True
    assert BadPixelRate().full_state_update is False


@pytest.mark.parametrize(
    ("pred", "target", "valid", "match"),
    [
        (torch.zeros(4, 4), torch.zeros(4, 4), None, r"`pred` must be \(B,1,H,W\) or \(B,H,W\)"),
        (torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4), None, r"`pred` must be"),
        (torch.zeros(1, 4, 4), torch.zeros(1, 4, 5), None, r"`pred` .* and `target` .* different shapes"),
        (torch.zeros(1, 4, 4), torch.zeros(1, 4, 4), torch.zeros(1, 4, 5, dtype=torch.bool), r"`valid` has shape"),
    ],
)
def test_shape_errors_name_the_argument(pred, target, valid, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        bad_pixel_rate(pred, target, valid)
    with pytest.raises(ValueError, match=match):
        BadPixelRate().update(pred, target, valid)


def test_other_input_errors() -> None:
    x = torch.ones(1, 2, 2)
    with pytest.raises(TypeError, match="`valid` must be a bool mask"):
        bad_pixel_rate(x, x, torch.ones(1, 2, 2))
    with pytest.raises(TypeError, match=r"`pred` must be a torch\.Tensor"):
        bad_pixel_rate(np.ones((1, 2, 2)), x)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="`threshold` must be a non-negative"):
        bad_pixel_rate(x, x, threshold=-1)
    with pytest.raises(InputError, match="`threshold` must be a non-negative"):
        BadPixelRate(threshold=float("nan"))
    with pytest.raises(InputError, match="`reduction` must be one of"):
        d1_error(x, x, reduction="mean")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="`reduction` must be one of"):
        EndPointError(reduction="mean")  # type: ignore[arg-type]


def test_integer_and_half_inputs() -> None:
    target = torch.tensor([[[4, 8, 0]]])
    pred = torch.tensor([[[4, 1, 3]]])
    assert float(bad_pixel_rate(pred, target)) == pytest.approx(0.5)
    assert float(end_point_error(pred.half(), target.half())) == pytest.approx(3.5)


@pytest.mark.parametrize("device", DEVICES)
def test_device_agnostic(device: str) -> None:
    pred, target, valid = _random_batch(50)
    expected = bad_pixel_rate(pred, target, valid)
    metric = BadPixelRate().to(device)
    metric.update(pred.to(device), target.to(device), valid.to(device))
    out = metric.compute()
    assert out.device.type == device
    torch.testing.assert_close(out.cpu(), expected)


def test_doctests() -> None:
    for module in (functional_module, disparity_module):
        result = doctest.testmod(module, extraglobs={"torch": torch}, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0 and result.attempted > 0, module.__name__


def test_real_kitti_ground_truth(realdata: Path) -> None:
    scenes = json.loads((realdata / "scenes.json").read_text())["scenes"]
    kitti = [s for s in scenes if s["disp"]["encoding"] == "png16" and s["disp"]["invalid"] == "zero"]
    if not kitti:
        pytest.skip("no PNG16 ground truth in scenes.json")
    raw = cv2.imread(str(realdata / kitti[0]["disp"]["path"]), cv2.IMREAD_UNCHANGED)
    gt = torch.from_numpy(raw.astype(np.float32) / kitti[0]["disp"]["scale"])[None, None]
    valid = gt[:, 0] > 0
    assert 0.1 < valid.float().mean().item() < 0.9  # sparse KITTI ground truth
    assert bad_pixel_rate(gt, gt).item() == 0.0 and end_point_error(gt, gt).item() == 0.0
    assert bad_pixel_rate(gt + 3.5, gt).item() == 1.0
    # a 3.5 px error is a D1 outlier exactly where 3.5 > 5 % of the true disparity, i.e. d < 70
    expected = ((gt[:, 0] < 70) & valid).sum().item() / valid.sum().item()
    assert d1_error(gt + 3.5, gt).item() == pytest.approx(expected, rel=1e-6)
    holes = gt.clone()
    holes[..., ::2] = float("nan")
    ref = _ref_per_image("density", holes[:, 0].numpy(), gt[:, 0].numpy(), valid.numpy())
    assert density(holes, valid).item() == pytest.approx(float(ref[0]), rel=1e-6)
