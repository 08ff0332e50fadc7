"""Smoothing filters of a disparity map: the border-aware median and the gated Gaussian ("bilateral").

Both follow the reference CUDA kernels of the MC-CNN / λ-ResMatch post-processing on ``(B, 1, H, W)`` maps, as
tensor code on every device (one op per window tap or one sort per window) and, for float32 CPU maps, as native
kernels (:mod:`~stereo_lightning.postprocess.native`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.checks import BACKENDS, check_choice
from stereo_lightning.errors import InputError
from stereo_lightning.postprocess import native
from stereo_lightning.postprocess._checks import check_disp
from stereo_lightning.postprocess.native import Backend

__all__ = ["GatedGaussianFilter", "MedianFilter", "gated_gaussian_filter", "median_filter"]


def _check_odd_size(size: int, fn: str) -> None:
    if isinstance(size, bool) or not isinstance(size, int) or size < 1 or size % 2 == 0:
        raise InputError(f"{fn}: size must be an odd int >= 1, got {size!r}")


def _check_gaussian(sigma: float, threshold: float, fn: str) -> None:
    if not sigma > 0:
        raise InputError(f"{fn}: sigma must be > 0, got {sigma!r}")
    if not threshold > 0:
        raise InputError(f"{fn}: threshold must be > 0, got {threshold!r}")


def median_filter(disp: Tensor, size: int = 5, backend: Backend = "auto") -> Tensor:
    """``size x size`` median using only the in-image samples: ``sorted(window)[n // 2]``.

    Near the border the window holds fewer samples (``n < size²``); for even ``n`` this is the upper median, as
    in the reference kernel.

    Args:
        disp: ``(B, 1, H, W)`` disparities.
        size: odd window size (5 in the pipeline).
        backend: ``"auto"`` (the native CPU kernel, a sorting network vectorised along each row, for float32 CPU
            maps without NaN and ``size <= 15`` where it builds; else the tensor code), ``"torch"`` or
            ``"native"``. Both give the same values.

    Returns:
        A new ``(B, 1, H, W)`` tensor.

    Raises:
        InputError: a bad ``size`` or ``backend``, or ``backend="native"`` for a map it does not take.
    """
    fn = "median_filter"
    check_disp(disp, "disp", fn)
    _check_odd_size(size, fn)
    batch, _, height, width = disp.shape
    radius = size // 2
    if radius == 0:
        check_choice(backend, BACKENDS, "backend", fn)
        return disp.clone()
    if native.use_native(backend, disp, fn, size <= native.MEDIAN_MAX_SIZE and not bool(torch.isnan(disp).any()),
                         f"float32 CPU disparities without NaN and size <= {native.MEDIAN_MAX_SIZE}"):
        return native.median(disp, size)
    padded = F.pad(disp, (radius, radius, radius, radius), value=float("inf"))
    windows = padded.unfold(2, size, 1).unfold(3, size, 1).reshape(batch, 1, height, width, size * size)
    ordered = windows.sort(dim=-1).values
    ys = torch.arange(height, device=disp.device)
    xs = torch.arange(width, device=disp.device)
    rows = (ys + radius).clamp(max=height - 1) - (ys - radius).clamp(min=0) + 1
    cols = (xs + radius).clamp(max=width - 1) - (xs - radius).clamp(min=0) + 1
    n = rows.view(height, 1) * cols.view(1, width)
    index = (n // 2).view(1, 1, height, width, 1).expand(batch, 1, height, width, 1)
    return ordered.gather(-1, index).squeeze(-1)


def _gaussian_window(sigma: float, device: torch.device | None = None) -> Tensor:
    """Unnormalised Gaussian ``exp(-(x² + y²) / (2σ²))`` on a ``(2⌈3σ⌉+1)²`` grid (float64)."""
    radius = math.ceil(3 * sigma)
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float64, device=device)
    sq = offsets.view(-1, 1) ** 2 + offsets.view(1, -1) ** 2
    return torch.exp(-sq / (2 * sigma * sigma))


def gated_gaussian_filter(disp: Tensor, sigma: float, threshold: float, backend: Backend = "auto") -> Tensor:
    """The pipeline's "bilateral" filter (``mean2d``): a Gaussian mean with a hard disparity gate.

    ``out(p) = Σ_q G_σ(q - p)·D(q) / Σ_q G_σ(q - p)`` over the in-image ``q`` of the ``(2⌈3σ⌉+1)²`` window with
    ``|D(q) - D(p)| < threshold``. The gate is on the disparity map itself (no image term and no exponential
    range kernel). ``p`` always passes its own gate, so the denominator is positive.

    Args:
        disp: ``(B, 1, H, W)`` finite disparities.
        sigma: σ (``blur_sigma``) of the spatial Gaussian, in pixels.
        threshold: ``blur_t``, the disparity gate (strict ``<``).
        backend: ``"auto"`` (the native CPU kernel, one pass over the window per row, for float32 CPU maps where it
            builds; else the tensor code, one whole-map op per window tap), ``"torch"`` or ``"native"``. Both sum
            the taps in the same order in float32.

    Returns:
        A new ``(B, 1, H, W)`` tensor.

    Raises:
        InputError: a non-positive ``sigma`` or ``threshold``, a bad ``backend``, or ``backend="native"`` for a map
            that is not float32 on the CPU.
        ValueError: non-finite disparities.
    """
    fn = "gated_gaussian_filter"
    check_disp(disp, "disp", fn)
    _check_gaussian(sigma, threshold, fn)
    if not bool(torch.isfinite(disp).all()):
        raise ValueError(f"{fn}: disp must be finite")
    window = _gaussian_window(sigma)
    if native.use_native(backend, disp, fn, True, "float32 CPU disparities"):
        return native.gated_gaussian(disp, window, threshold)
    _, _, height, width = disp.shape
    weights = window.tolist()
    radius = math.ceil(3 * sigma)
    work = disp.float() if disp.dtype in (torch.float16, torch.bfloat16) else disp
    # Outside the image: a finite value that always fails the gate, so 0 * value stays 0.
    sentinel = float(work.abs().max()) * 2 + 2 * float(threshold) + 1
    padded = F.pad(work, (radius, radius, radius, radius), value=sentinel)
    diff = torch.empty_like(work)
    distance = torch.empty_like(work)
    gate = torch.empty_like(work)
    num = torch.zeros_like(work)
    den = torch.zeros_like(work)
    for iy in range(2 * radius + 1):
        for ix in range(2 * radius + 1):
            w = weights[iy][ix]
            torch.sub(padded[:, :, iy : iy + height, ix : ix + width], work, out=diff)
            torch.abs(diff, out=distance)
            torch.lt(distance, threshold, out=gate)
            num.addcmul_(diff, gate, value=w)
            den.add_(gate, alpha=w)
    # Σ w·D(q) / Σ w == D(p) + Σ w·(D(q) - D(p)) / Σ w; the differences keep the sum small and accurate.
    return (work + num / den).to(disp.dtype)


class MedianFilter(nn.Module):
    """Border-aware median filter (:func:`median_filter`).

    Args:
        size: odd window size (5).
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see :func:`median_filter`).
    """

    def __init__(self, size: int = 5, backend: Backend = "auto") -> None:
        super().__init__()
        _check_odd_size(size, "MedianFilter")
        self.size = size
        self.backend: Backend = check_choice(backend, BACKENDS, "backend", "MedianFilter")

    def forward(self, disp: Tensor) -> Tensor:
        """Filter ``(B, 1, H, W)`` disparities."""
        return median_filter(disp, self.size, self.backend)

    def extra_repr(self) -> str:
        """Hyperparameters shown by ``print(module)``."""
        return f"size={self.size}, backend={self.backend!r}"


class GatedGaussianFilter(nn.Module):
    """The gated Gaussian ("bilateral", ``mean2d``) filter (:func:`gated_gaussian_filter`).

    Args:
        sigma: σ (``blur_sigma``), e.g. 4.64 for KITTI 2015 fast.
        threshold: ``blur_t``, e.g. 5.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see :func:`gated_gaussian_filter`).
    """

    def __init__(self, sigma: float, threshold: float, backend: Backend = "auto") -> None:
        super().__init__()
        _check_gaussian(sigma, threshold, "GatedGaussianFilter")
        self.sigma = float(sigma)
        self.threshold = float(threshold)
        self.backend: Backend = check_choice(backend, BACKENDS, "backend", "GatedGaussianFilter")

    def forward(self, disp: Tensor) -> Tensor:
        """Filter ``(B, 1, H, W)`` disparities."""
        return gated_gaussian_filter(disp, self.sigma, self.threshold, self.backend)

    def extra_repr(self) -> str:
        """Hyperparameters shown by ``print(module)``."""
        return f"sigma={self.sigma}, threshold={self.threshold}, backend={self.backend!r}"
