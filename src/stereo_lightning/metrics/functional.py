"""Masked disparity metrics: functional core shared by the :mod:`torchmetrics` classes.

Every metric follows the torchmetrics layering: a private ``_<name>_update`` returns *per-image sufficient
statistics* (a numerator and a denominator, each of shape ``(B,)``), :func:`_ratio_compute` reduces them, and the
public function chains the two. The :class:`~torchmetrics.Metric` classes in :mod:`stereo_lightning.metrics.disparity`
accumulate the same statistics, so function and class agree by construction.

Conventions (shared by all functions):

* ``pred`` and ``target`` are ``(B, 1, H, W)`` or ``(B, H, W)`` disparities (left reference); ``valid`` is a bool
  mask of shape ``(B, H, W)`` or ``(B, 1, H, W)``. When ``valid`` is ``None`` it defaults to ``target > 0`` (the
  dataset rule "0 = no ground truth"). Pixels whose target is not finite are never counted, whatever ``valid`` says.
* **Holes.** A prediction that is not finite (NaN, +-inf) or negative is a *hole* (no disparity was produced there,
  e.g. after a left-right check). Holes always count as **wrong** in :func:`bad_pixel_rate` and :func:`d1_error`.
  :func:`end_point_error` is computed over the valid pixels that are not holes (an error of a missing value is
  undefined); :func:`density` reports the fraction of valid pixels that are not holes, so the pair (EPE, density)
  describes a sparse prediction completely.
* **Reductions.** ``"images"`` (the default, what the MC-CNN/resmatch validation reports) averages the per-image
  rates over the images that have at least one counted pixel; ``"pixels"`` pools all pixels of the batch.
* **Empty masks.** A per-image value with no counted pixel is ``NaN``; such images are skipped by the ``"images"``
  reduction. A reduction with nothing to average returns ``NaN`` (never a silent 0).

Counts are ``int64`` and error sums ``float64``, so accumulating a whole validation set (for example 40 KITTI images,
17 M pixels, more than float32 counts exactly) stays exact.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from stereo_lightning.errors import InputError

Reduction = Literal["pixels", "images"]
_REDUCTIONS = ("pixels", "images")

__all__ = [
    "Reduction",
    "bad_pixel_rate",
    "bad_pixel_rate_per_image",
    "d1_error",
    "d1_error_per_image",
    "density",
    "density_per_image",
    "end_point_error",
    "end_point_error_per_image",
    "hole_mask",
]


# ---------------------------------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------------------------------
def _as_bhw(x: Tensor, name: str, fn: str) -> Tensor:
    """Return ``x`` as ``(B, H, W)``; accept ``(B, H, W)`` or ``(B, 1, H, W)``."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{fn}: `{name}` must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() == 4:
        if x.shape[1] != 1:
            raise ValueError(f"{fn}: `{name}` must be (B,1,H,W) or (B,H,W), got shape {tuple(x.shape)}")
        return x[:, 0]
    if x.dim() == 3:
        return x
    raise ValueError(f"{fn}: `{name}` must be (B,1,H,W) or (B,H,W), got shape {tuple(x.shape)}")


def _check_valid(valid: Tensor | None, shape: torch.Size, fn: str) -> Tensor | None:
    if valid is None:
        return None
    v = _as_bhw(valid, "valid", fn)
    if v.dtype != torch.bool:
        raise TypeError(f"{fn}: `valid` must be a bool mask, got dtype {v.dtype}")
    if v.shape != shape:
        raise ValueError(
            f"{fn}: `valid` has shape {tuple(valid.shape)}, which does not match the disparities {tuple(shape)}"
        )
    return v


def _check_pair(pred: Tensor, target: Tensor, valid: Tensor | None, fn: str) -> tuple[Tensor, Tensor, Tensor]:
    """Validate and flatten the channel axis; return ``(pred, target, mask)`` as ``(B, H, W)``."""
    p = _as_bhw(pred, "pred", fn)
    t = _as_bhw(target, "target", fn)
    if p.shape != t.shape:
        raise ValueError(f"{fn}: `pred` {tuple(pred.shape)} and `target` {tuple(target.shape)} have different shapes")
    if not p.is_floating_point():
        p = p.float()
    if not t.is_floating_point():
        t = t.float()
    v = _check_valid(valid, p.shape, fn)
    finite_target = torch.isfinite(t)
    mask = (t > 0) & finite_target if v is None else v & finite_target
    return p, t, mask


def _check_threshold(value: float, name: str, fn: str) -> float:
    value = float(value)
    if not value >= 0.0:  # also rejects NaN
        raise InputError(f"{fn}: `{name}` must be a non-negative number, got {value}")
    return value


def _check_reduction(reduction: str, fn: str) -> None:
    if reduction not in _REDUCTIONS:
        raise InputError(f"{fn}: `reduction` must be one of {_REDUCTIONS}, got {reduction!r}")


def hole_mask(pred: Tensor) -> Tensor:
    """Where a disparity map has no prediction: not finite or negative.

    Args:
        pred: disparities of any shape.

    Returns:
        A bool tensor of the same shape, ``True`` at holes.
    """
    return ~torch.isfinite(pred) | (pred < 0)


def _count(mask: Tensor) -> Tensor:
    return mask.sum(dim=(-2, -1), dtype=torch.int64)


# ---------------------------------------------------------------------------------------------------------------------
# Update / compute
# ---------------------------------------------------------------------------------------------------------------------
def _bad_pixel_update(pred: Tensor, target: Tensor, valid: Tensor | None, threshold: float) -> tuple[Tensor, Tensor]:
    """Per-image ``(num_wrong, num_valid)``, both ``(B,)`` int64; wrong = ``|pred - target| > threshold`` or hole."""
    fn = "bad_pixel_rate"
    threshold = _check_threshold(threshold, "threshold", fn)
    p, t, mask = _check_pair(pred, target, valid, fn)
    wrong = hole_mask(p) | ((p - t).abs() > threshold)
    return _count(wrong & mask), _count(mask)


def _d1_update(
    pred: Tensor, target: Tensor, valid: Tensor | None, abs_threshold: float, rel_threshold: float
) -> tuple[Tensor, Tensor]:
    """Per-image ``(num_outliers, num_valid)``; outlier = ``|e| > abs_threshold`` **and** ``|e| > rel * target``."""
    fn = "d1_error"
    abs_threshold = _check_threshold(abs_threshold, "abs_threshold", fn)
    rel_threshold = _check_threshold(rel_threshold, "rel_threshold", fn)
    p, t, mask = _check_pair(pred, target, valid, fn)
    err = (p - t).abs()
    wrong = hole_mask(p) | ((err > abs_threshold) & (err > rel_threshold * t.abs()))
    return _count(wrong & mask), _count(mask)


def _epe_update(pred: Tensor, target: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor]:
    """Per-image ``(sum |pred - target|, num_pixels)`` over valid non-hole pixels; float64 and int64 ``(B,)``."""
    p, t, mask = _check_pair(pred, target, valid, "end_point_error")
    mask = mask & ~hole_mask(p)
    err = torch.where(mask, (p - t).abs(), torch.zeros((), dtype=p.dtype, device=p.device))
    return err.sum(dim=(-2, -1), dtype=torch.float64), _count(mask)


def _density_update(pred: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor]:
    """Per-image ``(num_predicted, num_valid)``; ``valid=None`` counts every pixel."""
    fn = "density"
    p = _as_bhw(pred, "pred", fn)
    v = _check_valid(valid, p.shape, fn)
    mask = torch.ones_like(p, dtype=torch.bool) if v is None else v
    return _count(mask & ~hole_mask(p)), _count(mask)


def _per_image_ratio(numerator: Tensor, denominator: Tensor) -> Tensor:
    """``numerator / denominator`` per image as float64, ``NaN`` where the denominator is 0."""
    num = numerator.to(torch.float64)
    den = denominator.to(torch.float64)
    return torch.where(den > 0, num / den.clamp_min(1), torch.full_like(num, float("nan")))


def _ratio_compute(numerator: Tensor, denominator: Tensor, reduction: Reduction = "images") -> Tensor:
    """Reduce per-image statistics ``(B,)`` to a scalar float32.

    ``"pixels"``: ``sum(numerator) / sum(denominator)``. ``"images"``: mean of the per-image ratios over images with a
    non-zero denominator. ``NaN`` when nothing is counted.
    """
    _check_reduction(reduction, "_ratio_compute")
    den = denominator.to(torch.float64)
    num = numerator.to(torch.float64)
    nan = torch.full((), float("nan"), dtype=torch.float64, device=num.device)
    # torch.where instead of Python branches: no host-device synchronisation on CUDA.
    if reduction == "pixels":
        total = den.sum()
        out = torch.where(total > 0, num.sum() / total.clamp_min(1), nan)
    else:
        counted = den > 0
        n = counted.sum()
        rates = torch.where(counted, num / den.clamp_min(1), torch.zeros_like(num))
        out = torch.where(n > 0, rates.sum() / n.clamp_min(1), nan)
    return out.to(torch.float32)


# ---------------------------------------------------------------------------------------------------------------------
# Public functions
# ---------------------------------------------------------------------------------------------------------------------
def bad_pixel_rate_per_image(
    pred: Tensor, target: Tensor, valid: Tensor | None = None, threshold: float = 3.0
) -> Tensor:
    """Fraction of valid pixels with ``|pred - target| > threshold`` (holes count as wrong), one value per image.

    Args:
        pred: predicted disparity ``(B,1,H,W)`` or ``(B,H,W)``.
        target: ground-truth disparity, same shape; 0 means no ground truth when ``valid`` is ``None``.
        valid: optional bool mask ``(B,H,W)`` or ``(B,1,H,W)``; defaults to ``target > 0``.
        threshold: error threshold in pixels (strict ``>``, as in the MC-CNN/resmatch validation).

    Returns:
        ``(B,)`` float64 rates in ``[0, 1]``; ``NaN`` for an image without valid pixels.
    """
    return _per_image_ratio(*_bad_pixel_update(pred, target, valid, threshold))


def bad_pixel_rate(
    pred: Tensor,
    target: Tensor,
    valid: Tensor | None = None,
    threshold: float = 3.0,
    reduction: Reduction = "images",
) -> Tensor:
    r"""Bad-pixel rate: :math:`\#\{|\hat d - d| > t\} / \#\{\text{valid}\}`, holes counted as wrong.

    KITTI 2012 ``Out-Noc`` with ``t = 3``; half-resolution Middlebury proxy with ``t = 1``; MiddEval3 ``bad-2.0``
    with ``t = 2`` at full resolution. See the module docstring for masks, holes and empty masks.

    Args:
        pred: predicted disparity ``(B,1,H,W)`` or ``(B,H,W)``.
        target: ground-truth disparity, same shape.
        valid: optional bool mask; defaults to ``target > 0``.
        threshold: error threshold in pixels (strict ``>``).
        reduction: ``"images"`` (mean of per-image rates) or ``"pixels"`` (pooled over the batch).

    Returns:
        A float32 scalar in ``[0, 1]``, ``NaN`` if no pixel is valid.

    Example:
        >>> pred = torch.tensor([[[1.0, 5.0], [float("nan"), 2.0]]])
        >>> target = torch.tensor([[[1.0, 1.0], [3.0, 0.0]]])
        >>> bad_pixel_rate(pred, target, threshold=3.0)  # 3 valid pixels: ok, |4| > 3, hole
        tensor(0.6667)
    """
    _check_reduction(reduction, "bad_pixel_rate")
    return _ratio_compute(*_bad_pixel_update(pred, target, valid, threshold), reduction)


def d1_error_per_image(
    pred: Tensor,
    target: Tensor,
    valid: Tensor | None = None,
    abs_threshold: float = 3.0,
    rel_threshold: float = 0.05,
) -> Tensor:
    """KITTI 2015 D1 outlier rate per image (see :func:`d1_error`); ``(B,)`` float64, ``NaN`` for empty masks."""
    return _per_image_ratio(*_d1_update(pred, target, valid, abs_threshold, rel_threshold))


def d1_error(
    pred: Tensor,
    target: Tensor,
    valid: Tensor | None = None,
    abs_threshold: float = 3.0,
    rel_threshold: float = 0.05,
    reduction: Reduction = "images",
) -> Tensor:
    r"""KITTI 2015 D1: a pixel is an outlier when :math:`|e| > 3` px **and** :math:`|e| / d > 5\%`.

    ``|e| = |pred - target|``; holes are outliers. The devkit reports it on ``disp_noc_0`` (D1-noc) and ``disp_occ_0``
    (D1-all); pass the matching ``valid`` mask. (The resmatch validation applies no 5 % rule; that is
    :func:`bad_pixel_rate` with ``threshold=3``.)

    Args:
        pred: predicted disparity ``(B,1,H,W)`` or ``(B,H,W)``.
        target: ground-truth disparity, same shape.
        valid: optional bool mask; defaults to ``target > 0``.
        abs_threshold: absolute error threshold in pixels.
        rel_threshold: relative error threshold (fraction of the true disparity).
        reduction: ``"images"`` or ``"pixels"``; the official benchmark pools pixels over the test set.

    Returns:
        A float32 scalar in ``[0, 1]``, ``NaN`` if no pixel is valid.
    """
    _check_reduction(reduction, "d1_error")
    return _ratio_compute(*_d1_update(pred, target, valid, abs_threshold, rel_threshold), reduction)


def end_point_error_per_image(pred: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """Mean ``|pred - target|`` over the valid non-hole pixels of each image; ``(B,)`` float64, ``NaN`` if none."""
    return _per_image_ratio(*_epe_update(pred, target, valid))


def end_point_error(
    pred: Tensor, target: Tensor, valid: Tensor | None = None, reduction: Reduction = "images"
) -> Tensor:
    """Average end-point error (mean absolute disparity error) in pixels.

    Holes (non-finite or negative predictions) are left out: report :func:`density` alongside.

    Args:
        pred: predicted disparity ``(B,1,H,W)`` or ``(B,H,W)``.
        target: ground-truth disparity, same shape.
        valid: optional bool mask; defaults to ``target > 0``.
        reduction: ``"images"`` or ``"pixels"``.

    Returns:
        A float32 scalar, ``NaN`` if no pixel is counted.
    """
    _check_reduction(reduction, "end_point_error")
    return _ratio_compute(*_epe_update(pred, target, valid), reduction)


def density_per_image(pred: Tensor, valid: Tensor | None = None) -> Tensor:
    """Fraction of ``valid`` pixels (all pixels if ``None``) with a finite, non-negative prediction; ``(B,)``."""
    return _per_image_ratio(*_density_update(pred, valid))


def density(pred: Tensor, valid: Tensor | None = None, reduction: Reduction = "images") -> Tensor:
    """Fraction of pixels that carry a prediction (finite and non-negative), as reported by the KITTI devkit.

    Args:
        pred: predicted disparity ``(B,1,H,W)`` or ``(B,H,W)``.
        valid: optional bool mask restricting the pixels considered; ``None`` = every pixel.
        reduction: ``"images"`` or ``"pixels"``.

    Returns:
        A float32 scalar in ``[0, 1]``, ``NaN`` if the mask is empty.
    """
    _check_reduction(reduction, "density")
    return _ratio_compute(*_density_update(pred, valid), reduction)
