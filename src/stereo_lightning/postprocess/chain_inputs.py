"""The input checks of :class:`~stereo_lightning.postprocess.pipeline.StereoPipeline`'s chain; its interpolation."""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from stereo_lightning.checks import channel0, check_max_disp
from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.disparity import interpolate_mismatches, interpolate_occlusions
from stereo_lightning.postprocess.native import Backend

__all__ = ["INTERPOLATE_OCCLUSIONS", "Interpolation", "check_chain_inputs", "check_interpolation", "interpolation"]

_FN = "StereoPipeline"

Interpolation = bool | Literal["occlusions"]
#: The ``interpolate`` value that fills the occlusions only (the mismatched pixels keep their disparity).
INTERPOLATE_OCCLUSIONS = "occlusions"


def check_interpolation(interpolate: object, left_right_check: bool) -> Interpolation:
    """``interpolate`` of the pipeline: ``True``, ``False`` or ``"occlusions"`` (the first and last need the check).

    Raises:
        InputError: another value, or interpolation without the left-right check.
    """
    if interpolate != INTERPOLATE_OCCLUSIONS and not isinstance(interpolate, bool):
        raise InputError(f"{_FN}: interpolate must be true, false or 'occlusions', got {interpolate!r}")
    if interpolate and not left_right_check:
        raise InputError(f"{_FN}: interpolate={interpolate!r} needs left_right_check=True (the labels come from it)")
    return interpolate  # type: ignore[return-value]


def interpolation(disp: Tensor, labels: Tensor, mode: Interpolation, backend: Backend) -> Tensor:
    """The occlusion fill, then (``mode is True``) the mismatch interpolation of the left-right labels."""
    if not mode:
        return disp
    disp = interpolate_occlusions(disp, labels)
    return interpolate_mismatches(disp, labels, backend) if mode is True else disp


def check_chain_inputs(
    cost_left: object, cost_right: Tensor | None, image_left: Tensor, image_right: Tensor, max_disp: int,
    needs_right: bool,
) -> tuple[Tensor, Tensor | None, Tensor, Tensor]:
    """The chain's volumes and the images' float32 channel 0 on the volumes' device, after the shape checks.

    Returns:
        ``(cost_left, cost_right, left0, right0)``; ``cost_right`` is ``None`` when ``needs_right`` is false.

    Raises:
        ValueError: on inconsistent shapes, a missing right volume or a bad ``max_disp``.
    """
    if not isinstance(cost_left, Tensor) or cost_left.dim() != 4:
        shape = tuple(cost_left.shape) if isinstance(cost_left, Tensor) else type(cost_left).__name__
        raise ValueError(f"{_FN}: cost_left must be (B, D, H, W), got {shape}")
    batch, num_disp, height, width = cost_left.shape
    check_max_disp(max_disp, _FN)
    if num_disp != max_disp:
        raise ValueError(f"{_FN}: cost_left has D = {num_disp} disparity planes but max_disp is {max_disp}")
    if needs_right:
        if cost_right is None:
            raise ValueError(f"{_FN}: cost_right is required when left_right_check=True "
                             "(or set left_right_check=False)")
        if cost_right.shape != cost_left.shape:
            raise ValueError(f"{_FN}: cost_right must have the shape of cost_left {tuple(cost_left.shape)}, "
                             f"got {tuple(cost_right.shape)}")
    else:
        cost_right = None
    left0, right0 = channel0(image_left, "image_left", _FN), channel0(image_right, "image_right", _FN)
    for name, img in (("image_left", left0), ("image_right", right0)):
        if tuple(img.shape) != (batch, height, width):
            raise ValueError(
                f"{_FN}: {name} must be (B, H, W) = ({batch}, {height}, {width}) (or (B, C, H, W)) to "
                f"match the cost volume {tuple(cost_left.shape)}, got {tuple(img.shape)}"
            )
    return (cost_left, cost_right, left0.to(cost_left.device, torch.float32),
            right0.to(cost_left.device, torch.float32))
