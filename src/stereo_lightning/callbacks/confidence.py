"""TensorBoard pictures of a confidence: its histogram and its reliability diagram."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.utilities import rank_zero_only
from typing_extensions import override

from stereo_lightning.viz import plot_curve, to_chw_float

__all__ = ["LogConfidence"]


class LogConfidence(Callback):
    """Log the validation confidences of a task (e.g. :class:`~stereo_lightning.tasks.gdn.GDNTask`).

    The task keeps a sample of the epoch's confidences in ``pl_module.confidence_sample`` (a list of 1-D tensors)
    and its reliability diagram in ``pl_module.reliability`` (the dict of
    :class:`~stereo_lightning.metrics.calibration.CalibrationBins`); on rank zero, with a
    :class:`TensorBoardLogger`, this callback adds ``confidence/val`` (histogram) and ``confidence/reliability``
    (accuracy against mean confidence per bin, with the diagonal of a calibrated confidence).

    Args:
        every_n_epochs: log every n validation epochs.
    """

    def __init__(self, every_n_epochs: int = 1) -> None:
        self.every_n_epochs = max(1, int(every_n_epochs))

    @override
    @rank_zero_only
    def on_validation_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Draw and log the histogram and the reliability diagram."""
        if trainer.sanity_checking or trainer.current_epoch % self.every_n_epochs:
            return
        loggers = [lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)]
        if not loggers:
            return
        sample: list[torch.Tensor] = getattr(pl_module, "confidence_sample", [])
        reliability: dict[str, torch.Tensor] | None = getattr(pl_module, "reliability", None)
        picture = self.render(reliability) if reliability is not None else None
        for lg in loggers:
            if sample:
                lg.experiment.add_histogram("confidence/val", torch.cat(sample), trainer.global_step, bins="auto")
            if picture is not None:
                lg.experiment.add_image("confidence/reliability", to_chw_float(picture), trainer.global_step)

    @staticmethod
    def render(reliability: dict[str, Any]) -> np.ndarray | None:
        """The reliability diagram as an RGB picture, or ``None`` when every bin is empty."""
        accuracy = reliability["accuracy"].double().numpy()
        confidence = reliability["mean_confidence"].double().numpy()
        keep = np.isfinite(accuracy) & np.isfinite(confidence)
        if not keep.any():
            return None
        ece = float(reliability.get("ece", float("nan")))
        return plot_curve([np.array([0.0, 1.0]), confidence[keep]], [np.array([0.0, 1.0]), accuracy[keep]],
                          labels=["calibrated", "confidence"], title=f"reliability (ECE {ece:.3f})",
                          x_label="mean confidence", y_label="fraction correct", x_range=(0.0, 1.0),
                          y_range=(0.0, 1.0))
