"""TensorBoard images of validation and test disparities."""

from __future__ import annotations

from typing import Any

import numpy as np
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.utilities import rank_zero_only
from typing_extensions import override

from stereo_lightning.viz import disparity_comparison, to_chw_float


class LogDisparityImages(Callback):
    """Log, for a fixed set of validation / test pairs, left image | GT | predicted disparity, its error map.

    The task keeps its first ``num_logged_images`` pairs of an epoch in ``pl_module.image_examples`` (a list of
    dicts with ``id``, ``disp``, ``target``, ``mask``, ``max_disp`` and optionally ``left``, see
    :meth:`~stereo_lightning.tasks.base.StereoTask.keep_image_example`); this callback draws them on rank zero under
    ``images/<stage>/<i>`` (``stage``: ``val`` or ``test``) when the logger is a :class:`TensorBoardLogger` (other
    loggers are left alone).

    Args:
        threshold: error threshold in pixels of the red/green error map.
        every_n_epochs: log every n validation epochs (test epochs are always logged).
    """

    def __init__(self, threshold: float = 3.0, every_n_epochs: int = 1) -> None:
        self.threshold = threshold
        self.every_n_epochs = max(1, every_n_epochs)

    @override
    @rank_zero_only
    def on_validation_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Draw and log the kept examples."""
        if trainer.sanity_checking or trainer.current_epoch % self.every_n_epochs:
            return
        self._log(trainer, pl_module, "val")

    @override
    @rank_zero_only
    def on_test_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Draw and log the kept examples of the test run."""
        self._log(trainer, pl_module, "test")

    def _log(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        examples: list[dict[str, Any]] = getattr(pl_module, "image_examples", [])
        loggers = [lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)]
        if not examples or not loggers:
            return
        for i, ex in enumerate(examples):
            grid = self.render(ex, self.threshold)
            for lg in loggers:
                lg.experiment.add_image(f"images/{stage}/{i}", to_chw_float(grid), trainer.global_step)

    @staticmethod
    def render(example: dict[str, Any], threshold: float) -> np.ndarray:
        """The ``(H', W', 3)`` uint8 picture of one example (:func:`~stereo_lightning.viz.disparity_comparison`).

        [left |] ground truth | prediction (titled, with its bad-N), then its error map, a colour bar of
        ``0 ... max_disp`` and the legend of the error colours.
        """
        disp = example["disp"].squeeze(0).float().numpy()
        target = example["target"].squeeze(0).float().numpy()
        mask = example["mask"].numpy().astype(bool)
        left = example.get("left")
        return disparity_comparison({"prediction": disp}, target, mask, None if left is None else left.float()[:3],
                                    max_disp=float(example["max_disp"]), threshold=threshold)
