"""Disparity selection and refinement: WTA, left-right check, interpolation, sub-pixel, median, gated Gaussian.

Every function follows the corresponding reference CUDA kernel of the MC-CNN / λ-ResMatch post-processing and is
vectorised over pixels (loops run over disparities, directions, walking steps or window offsets only). This module
holds the selection (winner-takes-all, the :class:`DisparitySelector` interface) and the sub-pixel refinement, and
exports the steps between and after them: the left-right check and the outlier interpolation
(:mod:`~stereo_lightning.postprocess.outliers`) and the median and gated Gaussian filters
(:mod:`~stereo_lightning.postprocess.filters`).

Layouts: ``cost (B, D, H, W)`` with lower = better, ``disp (B, 1, H, W)`` float, ``conf (B, 1, H, W)`` in
``[0, 1]``, ``labels (B, H, W)`` int8 with :data:`CORRECT` = 0, :data:`MISMATCH` = 1, :data:`OCCLUSION` = 2.
"""

from __future__ import annotations

import abc

import torch
from torch import Tensor, nn

from stereo_lightning.checks import check_cost_volume
from stereo_lightning.postprocess import filters, outliers
from stereo_lightning.postprocess._checks import check_disp
from stereo_lightning.postprocess.filters import *  # noqa: F403 (the steps after the selection, exported here too)
from stereo_lightning.postprocess.native import Backend as Backend
from stereo_lightning.postprocess.outliers import *  # noqa: F403

__all__ = ["DisparitySelector", "SubpixelRefinement", "WinnerTakesAll", "subpixel_refinement", "winner_takes_all"]
__all__ += filters.__all__
__all__ += outliers.__all__


def winner_takes_all(cost: Tensor) -> Tensor:
    """Disparity of the lowest cost (the first one on ties).

    Args:
        cost: ``(B, D, H, W)`` cost volume, lower is better.

    Returns:
        ``(B, 1, H, W)`` float32 disparities in ``[0, D)``.
    """
    check_cost_volume(cost, "winner_takes_all")
    return cost.argmin(dim=1, keepdim=True).to(torch.float32)


class DisparitySelector(nn.Module, abc.ABC):
    """Interface of a disparity selection step: ``forward(cost) -> (disp, conf or None)``.

    ``disp`` is ``(B, 1, H, W)`` float; ``conf`` is ``(B, 1, H, W)`` in ``[0, 1]`` (e.g. the Global Disparity
    Network's confidence) or ``None`` when the selector has no confidence, which disables the confidence clause of
    the left-right check.
    """

    @abc.abstractmethod
    def forward(self, cost: Tensor) -> tuple[Tensor, Tensor | None]:
        """Select a disparity per pixel from a ``(B, D, H, W)`` cost volume."""


class WinnerTakesAll(DisparitySelector):
    """Arg-min over disparities (:func:`winner_takes_all`); no confidence."""

    def forward(self, cost: Tensor) -> tuple[Tensor, Tensor | None]:
        """Return ``(winner_takes_all(cost), None)``."""
        return winner_takes_all(cost), None


def subpixel_refinement(disp: Tensor, cost: Tensor) -> Tensor:
    """Refine integer disparities with the parabola through the costs at ``d - 1, d, d + 1``.

    With ``d = int(disp)`` and ``C-, C0, C+`` the costs at ``d - 1, d, d + 1``: if ``1 <= d < D - 1`` and
    ``2(C+ + C- - 2 C0) > 1e-5`` then ``d - clamp((C+ - C-) / (2(C+ + C- - 2 C0)), -1, 1)``, otherwise ``d``.
    Use the post-CBCA/SGM left volume (not the GDN scores). Fractional inputs are truncated first, like the
    reference kernel's integer conversion.

    Args:
        disp: ``(B, 1, H, W)`` disparities.
        cost: ``(B, D, H, W)`` cost volume, lower is better.

    Returns:
        ``(B, 1, H, W)`` float32 refined disparities.
    """
    fn = "subpixel_refinement"
    check_disp(disp, "disp", fn)
    check_cost_volume(cost, fn)
    batch, num_disp, height, width = cost.shape
    if (disp.shape[0], disp.shape[2], disp.shape[3]) != (batch, height, width):
        raise ValueError(f"{fn}: disp must be (B, 1, H, W) = ({batch}, 1, {height}, {width}) to match cost, "
                         f"got shape {tuple(disp.shape)}")
    if disp.device != cost.device:
        raise ValueError(f"{fn}: disp is on {disp.device} but cost is on {cost.device}")
    d = disp.long()

    def at(offset: int) -> Tensor:
        return cost.gather(1, (d + offset).clamp(0, num_disp - 1)).to(torch.float32)

    c_minus, c_zero, c_plus = at(-1), at(0), at(1)
    denom = 2 * (c_plus + c_minus - 2 * c_zero)
    ok = (d >= 1) & (d < num_disp - 1) & (denom > 1e-5)
    delta = ((c_plus - c_minus) / torch.where(ok, denom, 1.0)).clamp(-1.0, 1.0)
    base = d.to(torch.float32)
    return torch.where(ok, base - delta, base)


class SubpixelRefinement(nn.Module):
    """Sub-pixel enhancement (:func:`subpixel_refinement`)."""

    def forward(self, disp: Tensor, cost: Tensor) -> Tensor:
        """Refine ``disp`` with the ``(B, D, H, W)`` cost volume it was selected from."""
        return subpixel_refinement(disp, cost)


