"""Undo the data module's resizing: predictions back to the size of the images on disk."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["batch_geometry", "restore_original_size"]


def restore_original_size(disp: Tensor, orig_size: tuple[int, int], crop_top: int = 0, downscale: int = 1,
                          fill: float = float("nan")) -> Tensor:
    """Undo :class:`~stereo_lightning.data.datamodules.pairs.StereoPairDataModule`'s downscaling and bottom crop.

    A half-resolution map is upsampled ×2 with nearest neighbours and its disparities doubled (as the MiddEval3 SDK
    does); a bottom-cropped map is pasted into the bottom rows of a map of the original size filled with ``fill``.

    Args:
        disp: ``(B, 1, h, w)`` map (disparities or confidences).
        orig_size: ``(H, W)`` on disk.
        crop_top: rows removed at the top.
        downscale: 1 or 2.
        fill: value of the rows that were cropped away (NaN: no prediction).

    Returns:
        ``(B, 1, H, W)``.
    """
    height, width = orig_size
    out = disp
    if downscale != 1:
        out = F.interpolate(out.float(), size=(height - crop_top, width), mode="nearest") * downscale
    if crop_top > 0:
        full = out.new_full((out.shape[0], 1, height, width), fill)
        full[..., crop_top:, :] = out
        out = full
    return out


def batch_geometry(batch: dict[str, Any], disp: Tensor) -> tuple[tuple[int, int], int, int]:
    """``(orig_size, crop_top, downscale)`` of a one-pair batch (defaults: ``disp``'s size, 0, 1).

    Args:
        batch: a collated :class:`~stereo_lightning.types.StereoSample` batch (``orig_size``, ``crop_top`` and
            ``downscale`` are optional).
        disp: the prediction at run resolution.
    """
    if "orig_size" in batch:
        size = torch.as_tensor(batch["orig_size"]).reshape(-1, 2)[0]
        orig = (int(size[0]), int(size[1]))
    else:
        orig = (int(disp.shape[-2]), int(disp.shape[-1]))
    crop_top = int(torch.as_tensor(batch.get("crop_top", 0)).reshape(-1)[0])
    downscale = int(torch.as_tensor(batch.get("downscale", 1)).reshape(-1)[0])
    return orig, crop_top, downscale
