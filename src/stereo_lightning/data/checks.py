"""Argument and sample checks of the data package, written once and called at the public entry points.

Every function raises with a message that starts with ``name`` (the argument or the sample it checks), says what
was expected and shows what was given.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

__all__ = [
    "check_channels",
    "check_crop_size",
    "check_fraction",
    "check_image_pair",
    "check_mask",
    "check_min",
    "check_optional_min",
    "check_sample_shapes",
]


def check_channels(channels: Any, name: str = "channels") -> int:
    """``channels`` is 1 or 3; returns it as an int."""
    if isinstance(channels, bool) or channels not in (1, 3):
        raise ValueError(f"{name}: expected 1 or 3, got {channels!r}")
    return int(channels)


def check_min(value: Any, minimum: int, name: str) -> int:
    """``value`` is an integer ``>= minimum``; returns it as an int."""
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name}: expected >= {minimum}, got {value}")
    return int(value)


def check_optional_min(value: Any, minimum: int, name: str) -> int | None:
    """``value`` is ``None`` or an integer ``>= minimum``."""
    if value is None:
        return None
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name}: expected >= {minimum} or None, got {value}")
    return int(value)


def check_fraction(value: Any, name: str = "val_fraction") -> float:
    """``value`` lies in ``[0, 1)``; returns it as a float."""
    if not 0.0 <= float(value) < 1.0:
        raise ValueError(f"{name}: expected a value in [0, 1), got {value}")
    return float(value)


def check_crop_size(size: Any, name: str) -> tuple[int, int]:
    """``size`` is ``(H, W)`` with positive sides; returns it as a tuple of ints."""
    if size is None or len(size) != 2 or min(size) < 1:
        raise ValueError(f"{name}: expected (H, W) with positive sides, got {size}")
    return int(size[0]), int(size[1])


def check_image_pair(left: Tensor, right: Tensor, where: str, channels: int | None = None, detail: str = "") -> None:
    """``left`` is a ``(C, H, W)`` image (with ``channels`` channels when given) and ``right`` has its shape.

    Args:
        left: left image.
        right: right image.
        where: what the message names (a dataset sample, an argument).
        channels: required channel count, or ``None`` for 1 or 3.
        detail: appended to the size-mismatch message (e.g. the two file names).
    """
    allowed = (1, 3) if channels is None else (channels,)
    if not isinstance(left, Tensor) or left.dim() != 3 or left.shape[0] not in allowed:
        shape = tuple(left.shape) if isinstance(left, Tensor) else type(left).__name__
        want = f"({channels},H,W)" if channels is not None else "(C, H, W) with C in (1, 3)"
        raise ValueError(f"{where}: left must be {want}, got {shape}")
    if not isinstance(right, Tensor) or right.shape != left.shape:
        shape = tuple(right.shape) if isinstance(right, Tensor) else type(right).__name__
        raise ValueError(f"{where}: left {tuple(left.shape)} and right {shape} image sizes differ{detail}")


def check_mask(mask: Tensor, hw: tuple[int, int], where: str, key: str) -> None:
    """``mask`` is an ``hw`` bool tensor."""
    if tuple(mask.shape) != tuple(hw) or mask.dtype != torch.bool:
        raise ValueError(
            f"{where}: {key} must be a ({hw[0]},{hw[1]}) bool mask, got {mask.dtype} {tuple(mask.shape)}"
        )


def check_sample_shapes(sample: Mapping[str, Any], where: str, keys: Sequence[str] = ("disp", "disp_right")) -> None:
    """Ground-truth entries of a sample match its image size: ``(1, H, W)`` disparities, ``(H, W)`` bool masks.

    Args:
        sample: a :class:`~stereo_lightning.types.StereoSample`.
        where: what the message names.
        keys: the disparity keys to check (masks are ``valid`` and ``nonocc``).
    """
    hw = tuple(sample["left"].shape[1:])
    for key in keys:
        if key in sample and tuple(sample[key].shape) != (1, *hw):
            raise ValueError(f"{where}: {key} must be (1,{hw[0]},{hw[1]}), got {tuple(sample[key].shape)}")
    for key in ("valid", "nonocc"):
        if key in sample:
            check_mask(sample[key], hw, where, key)
    if int(sample["max_disp"]) <= 0:
        raise ValueError(f"{where}: max_disp must be positive, got {sample['max_disp']}")
