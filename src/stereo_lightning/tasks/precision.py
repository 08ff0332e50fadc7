"""Training precision: bfloat16 autocast with channels-last tensors where the device runs bfloat16 natively.

``precision="auto"`` selects bfloat16 only where it is fast: CUDA GPUs with bf16 tensor cores and CPUs with
AVX-512-BF16 or AMX (:func:`~stereo_lightning.models.gdn.native_bf16`). On other CPUs (AVX2 only, for example)
bfloat16 is emulated and slower than float32, so ``auto`` keeps float32 there. The weights and the optimizer stay
float32; autocast computes the convolutions and linear layers in bfloat16 and the losses in float32.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Literal

import torch
from torch import nn

from stereo_lightning.checks import check_choice
from stereo_lightning.models.gdn import native_bf16

__all__ = ["TRAINING_PRECISIONS", "TrainingPrecision", "apply_channels_last", "autocast_context",
           "resolve_training_precision"]

TrainingPrecision = Literal["auto", "bf16", "fp32"]
#: Accepted values of ``precision``.
TRAINING_PRECISIONS: tuple[str, ...] = ("auto", "bf16", "fp32")


def resolve_training_precision(precision: str, device: torch.device | str, owner: str = "MatchingCostTask") -> bool:
    """Whether to train in bfloat16 on ``device``.

    Args:
        precision: ``"auto"`` (bfloat16 where :func:`~stereo_lightning.models.gdn.native_bf16`), ``"bf16"`` or
            ``"fp32"``.
        device: the training device.
        owner: the caller named in the error message.

    Returns:
        ``True`` for bfloat16 autocast (with channels-last), ``False`` for float32.

    Raises:
        ValueError: an unknown ``precision``.
    """
    check_choice(precision, TRAINING_PRECISIONS, "precision", owner)
    if precision == "auto":
        return native_bf16(device)
    return precision == "bf16"


@contextlib.contextmanager
def autocast_context(device: torch.device | str, enabled: bool) -> Iterator[None]:
    """bfloat16 autocast on ``device`` when ``enabled``; a no-op context otherwise."""
    if not enabled:
        yield
        return
    with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16):
        yield


def apply_channels_last(module: nn.Module) -> nn.Module:
    """Store the 4-d weights of ``module`` in channels-last order (oneDNN's and cuDNN's fast layout for bf16)."""
    return module.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
