"""Paired transforms over a whole :class:`~stereo_lightning.types.StereoSample`.

A stereo sample is only consistent when its images, disparities and masks are changed together: a crop must cut
the same window out of ``left``, ``right``, ``disp``, ``disp_right``, ``valid``, ``nonocc`` (and every other
``(..., H, W)`` entry, plus the ``lightings`` images), and halving the resolution must halve the ground truth with
the same non-occlusion rule everywhere. The classes here take a sample and return a new one (the input is never
modified); :class:`Compose` chains them. The functional forms (:func:`to_channels`, :func:`normalize_image`,
:func:`half_image`, :func:`half_ground_truth`, ...) act on one tensor for code that has no sample at hand.

Half resolution (:class:`HalfResolution`, :func:`half_ground_truth`) follows the Middlebury preprocessing of the
reference code: images are 2×2 area averages, disparities are divided by 2 and every 2×2 block takes its
**second-smallest** valid value (a block needs two valid pixels), and a half-size pixel is **non-occluded only when
all four** full-size pixels are (``data/README.md`` explains the choice). An odd last row or column is dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor

from stereo_lightning.checks import check_channels, check_size

__all__ = [
    "BottomCrop",
    "CenterCrop",
    "Compose",
    "HalfResolution",
    "Normalize",
    "RandomCrop",
    "SampleTransform",
    "ToChannels",
    "crop_window",
    "half_disparity",
    "half_ground_truth",
    "half_image",
    "half_image_array",
    "half_nonocc",
    "normalize_image",
    "to_channels",
    "to_gray",
]

#: A callable from sample to sample (every class of this module is one).
SampleTransform = Callable[[Mapping[str, Any]], dict[str, Any]]

#: Keys that are never cropped or resized although they may be tensors.
_SIZE_KEYS = ("orig_size",)


# --------------------------------------------------------------------------------------------------- functional
def normalize_image(image: Tensor, eps: float = 1e-8) -> Tensor:
    """Standardise one image with its own statistics, as the MC-CNN preprocessing does.

    ``(x - mean) / std`` with mean and standard deviation over all channels and pixels of
    that image.

    Args:
        image: ``(C, H, W)`` or ``(B, C, H, W)``; a batch is normalised image by image.
        eps: floor on the standard deviation, so a constant image maps to zeros.

    Returns:
        A float32 tensor of the same shape.
    """
    if image.dim() not in (3, 4):
        raise ValueError(f"normalize_image: expected (C,H,W) or (B,C,H,W), got shape {tuple(image.shape)}")
    x = image.float()
    dims = tuple(range(x.dim() - 3, x.dim()))
    mean = x.mean(dim=dims, keepdim=True)
    std = x.std(dim=dims, keepdim=True, unbiased=True).clamp_min(eps)
    return (x - mean) / std


def to_gray(image: Tensor) -> Tensor:
    """Convert ``(..., 3, H, W)`` RGB in ``[0, 1]`` to ``(..., 1, H, W)`` luma (ITU-R BT.601, MATLAB ``rgb2gray``)."""
    if image.shape[-3] == 1:
        return image
    if image.shape[-3] != 3:
        raise ValueError(f"to_gray: expected 1 or 3 channels, got shape {tuple(image.shape)}")
    weights = torch.tensor([0.2989, 0.5870, 0.1140], dtype=image.dtype, device=image.device).view(3, 1, 1)
    return (image * weights).sum(dim=-3, keepdim=True)


def to_channels(image: Tensor, channels: int) -> Tensor:
    """``(..., C, H, W)`` with ``C`` in (1, 3) -> ``(..., channels, H, W)``.

    RGB becomes gray with the BT.601 weights (:func:`to_gray`); gray becomes RGB by repeating its channel. An image
    that already has ``channels`` channels is returned as it is.

    Args:
        image: ``(..., 1 or 3, H, W)`` tensor.
        channels: 1 or 3.

    Returns:
        The converted image (contiguous when a channel was repeated).
    """
    check_channels(channels, "to_channels")
    if image.dim() < 3 or image.shape[-3] not in (1, 3):
        raise ValueError(f"to_channels: expected (..., C, H, W) with C in (1, 3), got shape {tuple(image.shape)}")
    if image.shape[-3] == channels:
        return image
    if channels == 1:
        return to_gray(image)
    return image.expand(*image.shape[:-3], 3, *image.shape[-2:]).contiguous()


def crop_window(
    height: int, width: int, *, bottom_rows: int | None = None, size: tuple[int, int] | None = None
) -> tuple[int, int, int, int]:
    """Window ``(top, bottom, left, right)`` (half-open) of a bottom crop followed by a centre crop.

    Args:
        height: image height.
        width: image width.
        bottom_rows: keep the bottom rows (``None`` or a count >= ``height``: all).
        size: centre crop ``(H, W)`` after the bottom crop; a side larger than the image keeps the image's.

    Returns:
        ``(top, bottom, left, right)``.
    """
    top, bottom, left, right = 0, height, 0, width
    if bottom_rows is not None and bottom_rows < height:
        top = height - bottom_rows
    if size is not None:
        h, w = min(size[0], bottom - top), min(size[1], width)
        top += (bottom - top - h) // 2
        bottom = top + h
        left = (width - w) // 2
        right = left + w
    return top, bottom, left, right


def half_image_array(image: np.ndarray) -> np.ndarray:
    """Halve an ``(H, W, C)`` array with area averaging (``cv2.INTER_AREA``), dropping an odd last row/column."""
    h, w = image.shape[0] // 2, image.shape[1] // 2
    if h == 0 or w == 0:
        raise ValueError(f"half_image: image {image.shape} is too small to halve")
    out = cv2.resize(image[: 2 * h, : 2 * w], (w, h), interpolation=cv2.INTER_AREA)
    return out.reshape(h, w, image.shape[2]) if image.ndim == 3 else out


def half_image(image: Tensor) -> Tensor:
    """``(C, H, W)`` -> ``(C, H // 2, W // 2)`` with 2×2 area averaging (as :func:`half_image_array`)."""
    if image.dim() != 3:
        raise ValueError(f"half_image: expected (C, H, W), got shape {tuple(image.shape)}")
    half = half_image_array(image.detach().cpu().permute(1, 2, 0).numpy())
    return torch.from_numpy(np.ascontiguousarray(half)).permute(2, 0, 1).contiguous().to(image.device)


def _blocks(x: Tensor) -> Tensor:
    """``(H, W)`` -> ``(H // 2, W // 2, 4)``: the four pixels of every 2×2 block (odd last row/column dropped)."""
    h2, w2 = x.shape[-2] // 2, x.shape[-1] // 2
    return x[: 2 * h2, : 2 * w2].reshape(h2, 2, w2, 2).permute(0, 2, 1, 3).reshape(h2, w2, 4)


def half_disparity(disp: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Half-size disparity: ``disp / 2``, then the second-smallest valid value of every 2×2 block.

    Args:
        disp: ``(H, W)`` or ``(1, H, W)`` full-size disparity.
        valid: ``(H, W)`` bool, ground truth present (non-finite disparities count as invalid too).

    Returns:
        ``(disp, valid)``: ``(H // 2, W // 2)`` float32 (0 where invalid) and bool; a block is valid when at least
        two of its pixels are.
    """
    d = disp[0] if disp.dim() == 3 else disp
    if d.dim() != 2 or tuple(valid.shape) != tuple(d.shape):
        raise ValueError(f"half_disparity: disp {tuple(disp.shape)} and valid {tuple(valid.shape)} must be (H, W)")
    if d.shape[0] < 2 or d.shape[1] < 2:
        raise ValueError(f"half_disparity: disparity {tuple(d.shape)} is too small to halve")
    d = d.float()
    ok = valid.bool() & torch.isfinite(d)
    x = torch.where(ok, d / 2, torch.full_like(d, float("inf")))
    second = _blocks(x).sort(dim=-1).values[..., 1]
    half_valid = torch.isfinite(second)
    return torch.where(half_valid, second, torch.zeros_like(second)), half_valid


def half_nonocc(nonocc: Tensor) -> Tensor:
    """Half-size non-occlusion mask: a block is non-occluded only when **all four** of its pixels are.

    Args:
        nonocc: ``(H, W)`` bool full-size mask (restricted to valid pixels).

    Returns:
        ``(H // 2, W // 2)`` bool.
    """
    if nonocc.dim() != 2:
        raise ValueError(f"half_nonocc: expected an (H, W) mask, got shape {tuple(nonocc.shape)}")
    return _blocks(nonocc.bool()).all(dim=-1)


def half_ground_truth(disp: Tensor, valid: Tensor, nonocc: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Halve a ground truth: :func:`half_disparity` and :func:`half_nonocc` (restricted to the half-size valid).

    Args:
        disp: ``(1, H, W)`` or ``(H, W)`` disparity.
        valid: ``(H, W)`` bool.
        nonocc: ``(H, W)`` bool non-occlusion mask (``None``: equal to ``valid``).

    Returns:
        ``(disp, valid, nonocc)`` with ``disp`` shaped like the input (``(1, h, w)`` or ``(h, w)``).
    """
    half_disp, half_valid = half_disparity(disp, valid)
    mask = valid.bool() if nonocc is None else nonocc.bool() & valid.bool()
    half_noc = half_nonocc(mask) & half_valid
    if disp.dim() == 3:
        half_disp = half_disp.unsqueeze(0)
    return half_disp, half_valid, half_noc


# ------------------------------------------------------------------------------------------------ sample level
def _map_images(sample: Mapping[str, Any], fn: Callable[[Tensor], Tensor]) -> dict[str, Any]:
    """Apply ``fn`` to ``left``, ``right`` and every ``lightings`` image; other entries are kept."""
    out = dict(sample)
    for key in ("left", "right"):
        if key in out:
            out[key] = fn(out[key])
    if sample.get("lightings"):
        out["lightings"] = [[(fn(lp), fn(rp)) for lp, rp in exposures] for exposures in sample["lightings"]]
    return out


def _crop(sample: Mapping[str, Any], window: tuple[int, int, int, int]) -> dict[str, Any]:
    """Cut ``window`` out of every ``(..., H, W)`` tensor of the sample whose size is the image's."""
    height, width = (int(s) for s in sample["left"].shape[-2:])
    if window == (0, height, 0, width):
        return dict(sample)
    top, bottom, left, right = window
    out = dict(sample)
    for key, value in sample.items():
        if (isinstance(value, Tensor) and key not in _SIZE_KEYS and value.dim() >= 2
                and tuple(value.shape[-2:]) == (height, width)):
            out[key] = value[..., top:bottom, left:right]
    if sample.get("lightings"):
        out["lightings"] = [[(lp[..., top:bottom, left:right], rp[..., top:bottom, left:right])
                             for lp, rp in exposures] for exposures in sample["lightings"]]
    return out


class ToChannels:
    """Convert ``left``, ``right`` and the ``lightings`` images to ``channels`` (see :func:`to_channels`).

    Args:
        channels: 1 (BT.601 gray) or 3 (RGB; gray is repeated).
    """

    def __init__(self, channels: int) -> None:
        check_channels(channels, "ToChannels")
        self.channels = int(channels)

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The converted sample."""
        return _map_images(sample, lambda image: to_channels(image, self.channels))

    def __repr__(self) -> str:
        return f"ToChannels(channels={self.channels})"


class BottomCrop:
    """Keep the bottom ``rows`` rows of every image, disparity and mask (KITTI: 350, the reference preprocessing).

    Args:
        rows: rows kept; ``None`` keeps whole images, and so does an image with ``rows`` or fewer rows.
    """

    def __init__(self, rows: int | None) -> None:
        if rows is not None and int(rows) < 1:
            raise ValueError(f"BottomCrop: rows must be a positive row count or None, got {rows!r}")
        self.rows = None if rows is None else int(rows)

    def top(self, height: int) -> int:
        """First row kept of an image of ``height`` rows."""
        return 0 if self.rows is None else max(0, height - self.rows)

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The cropped sample."""
        height, width = (int(s) for s in sample["left"].shape[-2:])
        return _crop(sample, crop_window(height, width, bottom_rows=self.rows))

    def __repr__(self) -> str:
        return f"BottomCrop(rows={self.rows})"


class CenterCrop:
    """Centre crop ``(H, W)`` of every image, disparity and mask; a side larger than the image keeps the image's.

    Args:
        size: ``(H, W)`` with positive sides.
    """

    def __init__(self, size: tuple[int, int]) -> None:
        self.size = check_size(size, "size", "CenterCrop")

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The cropped sample."""
        height, width = (int(s) for s in sample["left"].shape[-2:])
        return _crop(sample, crop_window(height, width, size=self.size))

    def __repr__(self) -> str:
        return f"CenterCrop(size={self.size})"


class RandomCrop:
    """Crop a random ``(H, W)`` window out of every image, disparity and mask.

    The window position is drawn with ``torch.randint`` from ``generator`` (uniform over all positions); a side
    larger than the image keeps the image's.

    Args:
        size: ``(H, W)`` with positive sides.
        generator: the random generator (``None``: torch's global one).
    """

    def __init__(self, size: tuple[int, int], generator: torch.Generator | None = None) -> None:
        self.size = check_size(size, "size", "RandomCrop")
        self.generator = generator

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The cropped sample."""
        height, width = (int(s) for s in sample["left"].shape[-2:])
        h, w = min(self.size[0], height), min(self.size[1], width)
        top = int(torch.randint(0, height - h + 1, (1,), generator=self.generator))
        left = int(torch.randint(0, width - w + 1, (1,), generator=self.generator))
        return _crop(sample, (top, top + h, left, left + w))

    def __repr__(self) -> str:
        return f"RandomCrop(size={self.size})"


class HalfResolution:
    """Halve a sample: images, ``max_disp`` and ground truth (module docstring for the rule).

    ``left``, ``right`` and the ``lightings`` images become 2×2 area averages, ``max_disp`` becomes
    ``ceil(max_disp / 2)``, ``disp`` / ``valid`` / ``nonocc`` follow :func:`half_ground_truth` and ``disp_right`` is
    dropped (the half-size right ground truth is not used anywhere).

    Args:
        keep_full: also keep the full-size ground truth as ``full_disp`` / ``full_valid`` / ``full_nonocc`` so that
            an upsampled result can be scored at full resolution.
    """

    def __init__(self, keep_full: bool = True) -> None:
        self.keep_full = bool(keep_full)

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The halved sample."""
        out = _map_images(sample, half_image)
        out["max_disp"] = math.ceil(int(sample["max_disp"]) / 2)
        out.pop("disp_right", None)
        if "disp" in sample:
            valid = sample["valid"]
            nonocc = sample.get("nonocc", valid)
            if self.keep_full:
                out["full_disp"], out["full_valid"], out["full_nonocc"] = sample["disp"], valid, nonocc
            out["disp"], out["valid"], out["nonocc"] = half_ground_truth(sample["disp"], valid, nonocc)
        return out

    def __repr__(self) -> str:
        return f"HalfResolution(keep_full={self.keep_full})"


class Normalize:
    """Standardise ``left``, ``right`` and the ``lightings`` images, each on its own (:func:`normalize_image`)."""

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The normalised sample (float32 images)."""
        return _map_images(sample, lambda image: normalize_image(image).contiguous())

    def __repr__(self) -> str:
        return "Normalize()"


class Compose:
    """Apply sample transforms one after the other.

    Args:
        transforms: the transforms, in order; ``None`` entries are skipped.
    """

    def __init__(self, transforms: Iterable[SampleTransform | None]) -> None:
        self.transforms = [t for t in transforms if t is not None]
        for t in self.transforms:
            if not callable(t):
                raise TypeError(f"Compose: expected callables, got {type(t).__name__}")

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        """The transformed sample (a new dict even without transforms)."""
        out = dict(sample)
        for t in self.transforms:
            out = t(out)
        return out

    def __repr__(self) -> str:
        return f"Compose([{', '.join(repr(t) for t in self.transforms)}])"
