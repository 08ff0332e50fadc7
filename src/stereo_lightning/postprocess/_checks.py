"""Argument checks of the disparity-map functions (:mod:`.disparity`, :mod:`.outliers`, :mod:`.filters`)."""

from __future__ import annotations

from torch import Tensor

from stereo_lightning.checks import check_float_tensor, check_shape


def check_disp(disp: Tensor, name: str, fn: str) -> None:
    """``disp`` is a non-empty floating point ``(B, 1, H, W)`` map (a disparity or confidence map)."""
    check_float_tensor(check_shape(disp, "B 1 H W", name, fn), name, fn, allow_empty=False)
