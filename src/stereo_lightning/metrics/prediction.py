"""Classic confidence of a prediction, and the most confident pixels of a map.

A cost-volume measure of :mod:`~stereo_lightning.metrics.confidence` is read at the pipeline's final disparity.
The post-processing keeps the left volume after aggregation (``cost_left`` of
:meth:`~stereo_lightning.postprocess.StereoPipeline.run_network`, the volume of its sub-pixel step); a measure reads
it at the final disparity rounded to the nearest plane (the argmin where the map has no value). LRD compares with the
right view's volume, which the chain does not keep: it is read off the same left volume,
``C_R[d, y, x] = C_L[d, y, x + d]`` (exact for raw matching costs; after SGM, whose paths run on each view's own
volume, an approximation of the right view's aggregated cost). Every measure is higher = more confident.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from stereo_lightning.errors import InputError
from stereo_lightning.metrics.confidence import confidence_measure

__all__ = ["PREDICTION_MEASURES", "PredictionMeasure", "most_confident", "prediction_confidence", "right_view_volume"]

PredictionMeasure = Literal["pkrn", "lrd", "msm", "cur", "nem"]
#: The classic measures a prediction can carry.
PREDICTION_MEASURES: tuple[str, ...] = ("pkrn", "lrd", "msm", "cur", "nem")


def right_view_volume(cost_left: Tensor) -> Tensor:
    """``C_R[d, y, x] = C_L[d, y, x + d]`` of a ``(B, D, H, W)`` left volume; the maximum cost where ``x + d >= W``.

    Example:
        >>> cost = torch.arange(8.0).reshape(1, 2, 1, 4)
        >>> right_view_volume(cost)[0, :, 0].tolist()
        [[0.0, 1.0, 2.0, 3.0], [5.0, 6.0, 7.0, 7.0]]
    """
    right = torch.empty_like(cost_left).fill_(float(cost_left.amax()))
    width = cost_left.shape[-1]
    for d in range(min(cost_left.shape[1], width)):
        right[:, d, :, : width - d] = cost_left[:, d, :, d:]
    return right


def prediction_confidence(measure: str, cost_left: Tensor, disp: Tensor) -> Tensor:
    """The ``measure`` confidence ``(B, 1, H, W)`` float32 of the disparity ``disp`` ``(B, 1, H, W)``.

    Args:
        measure: one of :data:`PREDICTION_MEASURES`.
        cost_left: the left volume after aggregation ``(B, D, H, W)`` (any float dtype; read as float32).
        disp: the final disparity at the volume's resolution; NaN / inf / negative values take the argmin.

    Raises:
        InputError: an unknown measure.
    """
    if measure not in PREDICTION_MEASURES:
        raise InputError(f"confidence_measure must be one of {list(PREDICTION_MEASURES)}, got {measure!r}")
    cost = cost_left.float()
    d = disp.to(cost.device, torch.float32).reshape(cost.shape[0], 1, *cost.shape[-2:])
    d = torch.where(torch.isfinite(d) & (d >= 0), d, cost.argmin(dim=1, keepdim=True).float())
    d = d.clamp(max=float(cost.shape[1] - 1))
    right = right_view_volume(cost) if measure == "lrd" else None
    return confidence_measure(measure, cost, right, d).float()  # type: ignore[arg-type]


def most_confident(confidence: Tensor, density: float, valid: Tensor | None = None) -> Tensor:
    """The mask of the ``round(density * N)`` most confident of the ``N`` pixels of ``valid`` (ties: first in order).

    Example:
        >>> most_confident(torch.tensor([[0.1, 0.9, 0.5, 0.7]]), 0.5).tolist()
        [[False, True, False, True]]

    Args:
        confidence: a map of any shape, higher = more confident; NaN pixels are never kept.
        density: the share of the pixels to keep, in ``(0, 1]``.
        valid: the pixels that have a disparity (default: every pixel).

    Returns:
        A bool tensor of ``confidence``'s shape.
    """
    if not 0.0 < float(density) <= 1.0:
        raise InputError(f"density must be in (0, 1], got {density!r}")
    conf = confidence.float()
    usable = ~torch.isnan(conf) if valid is None else (valid.bool() & ~torch.isnan(conf))
    flat = torch.where(usable, conf, torch.full_like(conf, float("-inf"))).reshape(-1)
    count = round(float(density) * int(usable.sum()))
    keep = torch.zeros(flat.shape, dtype=torch.bool, device=flat.device)
    if count > 0:
        order = torch.argsort(flat, descending=True, stable=True)
        keep[order[:count]] = True
    return keep.reshape(conf.shape) & usable
