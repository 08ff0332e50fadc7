r"""Calibration of a confidence: reliability diagram, confidence histogram and expected calibration error.

A confidence :math:`c \in [0, 1]` (e.g. the GDN's reflective sigmoid) is *calibrated* when, among the pixels with
confidence :math:`c`, a fraction :math:`c` is correct. With equal-width bins :math:`B_m` of ``[0, 1]``:

* reliability diagram: per bin, the mean confidence and the accuracy (fraction correct) of its samples;
* confidence histogram: per bin, the number of correct and of wrong samples;
* expected calibration error :math:`\mathrm{ECE} = \sum_m \frac{|B_m|}{n} \left|\mathrm{acc}(B_m) -
  \mathrm{conf}(B_m)\right|`.

:func:`calibration_bins` computes the per-bin sums; :class:`CalibrationBins` accumulates them over batches (sum
states, so DDP reduces them) for logging a histogram and a reliability diagram once per epoch.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric

from stereo_lightning.errors import InputError

__all__ = ["CalibrationBins", "calibration_bins", "expected_calibration_error", "reliability_diagram"]


def calibration_bins(confidence: Tensor, correct: Tensor, num_bins: int = 10) -> dict[str, Tensor]:
    """Per-bin sums of equal-width confidence bins over ``[0, 1]`` (the last bin includes 1).

    Args:
        confidence: confidences in ``[0, 1]``, any shape.
        correct: booleans (or 0 / 1) of the same shape: whether each prediction is correct.
        num_bins: number of bins.

    Returns:
        float64 ``(num_bins,)`` tensors: ``"count"``, ``"correct"`` (number of correct samples) and
        ``"confidence"`` (sum of the confidences).

    Raises:
        ValueError: on mismatched shapes, a bad ``num_bins`` or confidences outside ``[0, 1]``.
    """
    if isinstance(num_bins, bool) or not isinstance(num_bins, int) or num_bins < 1:
        raise InputError(f"calibration_bins: num_bins must be a positive int, got {num_bins!r}")
    if confidence.shape != correct.shape:
        raise ValueError(f"calibration_bins: confidence {tuple(confidence.shape)} and correct "
                         f"{tuple(correct.shape)} must have the same shape")
    conf = confidence.detach().flatten().to(torch.float64)
    if conf.numel() and not bool(((conf >= 0) & (conf <= 1)).all()):
        raise ValueError("calibration_bins: confidence must lie in [0, 1] (a probability, not a logit)")
    index = (conf * num_bins).long().clamp(max=num_bins - 1)
    ok = correct.detach().flatten().to(torch.float64)
    return {
        "count": torch.bincount(index, minlength=num_bins).to(torch.float64),
        "correct": torch.bincount(index, weights=ok, minlength=num_bins),
        "confidence": torch.bincount(index, weights=conf, minlength=num_bins),
    }


def reliability_diagram(bins: dict[str, Tensor]) -> dict[str, Tensor]:
    """Per-bin accuracy and mean confidence (NaN for empty bins) from :func:`calibration_bins` sums.

    Returns:
        ``"edges"`` ``(num_bins + 1,)``, ``"accuracy"``, ``"mean_confidence"``, ``"count"`` ``(num_bins,)``.
    """
    count = bins["count"]
    safe = count.clamp(min=1)
    empty = count == 0
    nan = torch.full_like(count, float("nan"))
    return {
        "edges": torch.linspace(0, 1, count.numel() + 1, dtype=count.dtype, device=count.device),
        "accuracy": torch.where(empty, nan, bins["correct"] / safe),
        "mean_confidence": torch.where(empty, nan, bins["confidence"] / safe),
        "count": count,
    }


def expected_calibration_error(bins: dict[str, Tensor]) -> Tensor:
    """ECE ``sum_m |B_m| / n * |acc(B_m) - conf(B_m)|`` from :func:`calibration_bins` sums (0 without samples)."""
    total = bins["count"].sum()
    gap = (bins["correct"] - bins["confidence"]).abs()  # |B_m| * |acc - conf|
    return gap.sum() / total.clamp(min=1)


class CalibrationBins(Metric):
    """Accumulates :func:`calibration_bins` over batches; ``compute()`` gives the reliability diagram and the ECE.

    Args:
        num_bins: number of equal-width bins over ``[0, 1]``.
    """

    full_state_update = False
    higher_is_better = False

    count: Tensor
    correct: Tensor
    confidence: Tensor

    def __init__(self, num_bins: int = 10) -> None:
        super().__init__()
        if isinstance(num_bins, bool) or not isinstance(num_bins, int) or num_bins < 1:
            raise InputError(f"CalibrationBins: num_bins must be a positive int, got {num_bins!r}")
        self.num_bins = num_bins
        for name in ("count", "correct", "confidence"):
            self.add_state(name, default=torch.zeros(num_bins, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, confidence: Tensor, correct: Tensor) -> None:
        """Add a batch of confidences in ``[0, 1]`` and their correctness (same shape)."""
        bins = calibration_bins(confidence, correct, self.num_bins)
        self.count += bins["count"].to(self.count.device)
        self.correct += bins["correct"].to(self.count.device)
        self.confidence += bins["confidence"].to(self.count.device)

    def compute(self) -> dict[str, Tensor]:
        """:func:`reliability_diagram` of the accumulated bins plus ``"ece"`` and the bins' ``"correct"`` counts."""
        bins = {"count": self.count, "correct": self.correct, "confidence": self.confidence}
        out = reliability_diagram(bins)
        out["correct"] = self.correct
        out["ece"] = expected_calibration_error(bins)
        return out
