"""The OpenCV semi-global block matching baseline (``StereoSGBM``), beside which the learned pipelines are scored.

Settings: ``StereoSGBM`` in full-scale 8-path mode (``MODE_HH``), 5×5 blocks, ``P1 = 8·3·5²`` and
``P2 = 32·3·5²`` (the OpenCV recommendation for 3-channel images), ``numDisparities`` = ``max_disp`` rounded up to
a multiple of 16, and OpenCV's ``stereo_match`` sample values for the rest (pre-filter cap 63, uniqueness 10 %,
speckle window 100 / range 32, left-right tolerance 1 px). Pixels without a disparity (failed uniqueness or
left-right check, speckles, the left border) are background-filled: each takes the smaller of the disparities of
its nearest valid neighbours on the same row, i.e. the farther surface, as occluded pixels usually belong to it.

Used by the ``sgbm`` tool (:mod:`stereo_lightning.tools.sgbm`, scored like :class:`PipelineTask`), the quickstart's
comparison (:mod:`stereo_lightning.tasks.comparison`) and the benchmarks. It depends on nothing of the package but
the argument checks.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import cv2
import numpy as np
import torch

from stereo_lightning.checks import check_choice
from stereo_lightning.errors import InputError

__all__ = ["MODES", "SGBMMode", "background_fill", "check_sgbm_settings", "sgbm_disparity", "sgbm_minimum_size"]

#: The names of OpenCV's matcher modes (``mode`` of :func:`sgbm_disparity`).
SGBMMode = Literal["sgbm", "hh", "sgbm3way", "hh4"]

#: OpenCV's matcher modes by name.
MODES: dict[SGBMMode, int] = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
                               "sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "hh4": cv2.STEREO_SGBM_MODE_HH4}


def background_fill(disp: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Fill each invalid pixel with the smaller of its nearest valid left and right neighbours on its row.

    Args:
        disp: ``(H, W)`` disparities.
        valid: ``(H, W)`` bool; default: finite and non-negative ``disp``.

    Returns:
        A float32 copy; rows without any valid pixel stay NaN.
    """
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"background_fill: disp must be (H, W), got shape {d.shape}")
    ok = np.isfinite(d) & (d >= 0) if valid is None else np.asarray(valid, dtype=bool) & np.isfinite(d)
    if ok.shape != d.shape:
        raise ValueError(f"background_fill: valid has shape {ok.shape}, disp {d.shape}")
    width = d.shape[1]
    cols = np.broadcast_to(np.arange(width), d.shape)
    before = np.maximum.accumulate(np.where(ok, cols, -1), axis=1)
    after = np.minimum.accumulate(np.where(ok, cols, width)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(d.shape[0])[:, None]
    left = np.where(before >= 0, d[rows, np.clip(before, 0, width - 1)], np.inf)
    right = np.where(after < width, d[rows, np.clip(after, 0, width - 1)], np.inf)
    filled = np.minimum(left, right)
    out = np.where(ok, d, filled)
    return np.where(np.isinf(out), np.nan, out).astype(np.float32)


def _to_u8(image: Any) -> np.ndarray:
    """``(C, H, W)`` tensor or ``(H, W, C)`` array in ``[0, 1]`` -> ``(H, W, 3)`` uint8 BGR for OpenCV."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = a.transpose(1, 2, 0)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.dtype != np.uint8:
        a = np.rint(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return np.ascontiguousarray(a[:, :, ::-1])


def check_sgbm_settings(block_size: object, mode: object, fn: str) -> None:
    """Check the block side (odd, positive) and the mode of :func:`sgbm_disparity`.

    Raises:
        InputError: ``"{fn}: block_size must be odd and positive, got 4"``, or a mode outside :data:`MODES`.
    """
    check_choice(mode, MODES, "mode", fn)
    if isinstance(block_size, bool) or not isinstance(block_size, int) or block_size < 1 or block_size % 2 == 0:
        raise InputError(f"{fn}: block_size must be odd and positive, got {block_size!r}")


def sgbm_minimum_size(max_disp: int, block_size: int) -> tuple[int, int]:
    """The smallest ``(H, W)`` :func:`sgbm_disparity` matches: any height, wider than the search and half a block.

    OpenCV's ``StereoSGBM`` needs ``W - numDisparities > block_size // 2``, with ``numDisparities`` = ``max_disp``
    rounded up to a multiple of 16 (a narrower pair fails inside OpenCV).

    Example:
        >>> sgbm_minimum_size(64, 5), sgbm_minimum_size(70, 5)
        ((1, 67), (1, 83))
    """
    return 1, 16 * math.ceil(int(max_disp) / 16) + int(block_size) // 2 + 1


def sgbm_disparity(
    left: Any,
    right: Any,
    max_disp: int,
    *,
    block_size: int = 5,
    mode: SGBMMode = "hh",
    uniqueness_ratio: int = 10,
    speckle_window: int = 100,
    speckle_range: int = 32,
    disp12_max_diff: int = 1,
    pre_filter_cap: int = 63,
    fill: bool = True,
) -> np.ndarray:
    """OpenCV ``StereoSGBM`` disparity of one pair (module docstring for the settings).

    Args:
        left: left image, ``(C, H, W)`` tensor or ``(H, W, C)`` array in ``[0, 1]`` (or uint8), RGB or gray.
        right: right image.
        max_disp: exclusive disparity bound (rounded up to a multiple of 16 for OpenCV).
        block_size: odd matching block side.
        mode: ``hh`` (8 paths, full DP), ``sgbm`` (5 paths), ``sgbm3way``, ``hh4``.
        uniqueness_ratio: OpenCV ``uniquenessRatio`` (percent).
        speckle_window: ``speckleWindowSize`` (0 disables the speckle filter).
        speckle_range: ``speckleRange``.
        disp12_max_diff: left-right tolerance (negative disables the check).
        pre_filter_cap: ``preFilterCap``.
        fill: background-fill the invalid pixels (:func:`background_fill`); otherwise they are NaN.

    Returns:
        ``(H, W)`` float32 disparities (NaN = none).

    Raises:
        InputError: for a mode, block side or ``max_disp`` out of range, images of different sizes, or images
            smaller than :func:`sgbm_minimum_size`.
    """
    check_sgbm_settings(block_size, mode, "sgbm_disparity")
    if isinstance(max_disp, bool) or int(max_disp) < 1:
        raise InputError(f"sgbm_disparity: max_disp must be a positive int, got {max_disp!r}")
    left_u8, right_u8 = _to_u8(left), _to_u8(right)
    if left_u8.shape != right_u8.shape:
        raise InputError(f"sgbm_disparity: left {left_u8.shape[:2]} and right {right_u8.shape[:2]} sizes differ")
    num_disp = 16 * math.ceil(int(max_disp) / 16)
    min_height, min_width = sgbm_minimum_size(max_disp, block_size)
    height, width = left_u8.shape[:2]
    if height < min_height or width < min_width:
        raise InputError(f"sgbm_disparity: images of {height}x{width} (H x W) are smaller than the {min_height}x"
                         f"{min_width} (H x W) OpenCV StereoSGBM needs for max_disp {max_disp} ({num_disp} "
                         f"disparities) and block_size {block_size}")
    channels = 3
    matcher = cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=num_disp,
        blockSize=block_size,
        P1=8 * channels * block_size**2,
        P2=32 * channels * block_size**2,
        disp12MaxDiff=disp12_max_diff,
        preFilterCap=pre_filter_cap,
        uniquenessRatio=uniqueness_ratio,
        speckleWindowSize=speckle_window,
        speckleRange=speckle_range,
        mode=MODES[mode],
    )
    raw = matcher.compute(left_u8, right_u8).astype(np.float32) / 16.0
    valid = raw >= 0
    if fill:
        return background_fill(raw, valid)
    return np.where(valid, raw, np.nan).astype(np.float32)
