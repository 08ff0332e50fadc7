"""Training the Global Disparity Network with the reflective confidence loss (Shaked & Wolf, CVPR 2017, §4).

Training batches are either dense tiles ``{"cost": (B, D, t + 8, t + 8), "disp": (B, t, t)}``
(:class:`~stereo_lightning.data.cost_patches.CostTileDataset`: the network runs its valid convolutions over the
tile and the loss is taken over the tile's sample pixels, ``disp >= 0``) or 9×9×D cost patches
``{"cost": (B, D, 9, 9), "disp": (B,)}`` (:class:`~stereo_lightning.data.cost_patches.CostPatchDataset`: the
network scores the centre pixel); both give the same outputs at the same pixels. The batch's ``disp`` tells them
apart. :class:`~stereo_lightning.losses.gdn.ReflectiveLoss` combines the weighted NLL of the disparity classes with
the BCE of the confidence head against the reflective label ``|argmax - d| <= 1``.

Validation batches are whole volumes of validation images with their ground truth
(:class:`~stereo_lightning.data.cost_patches.CostVolumeDataset`): the network runs fully convolutionally
(the pipeline's GDN selection step, :class:`~stereo_lightning.postprocess.gdn.GDNSelector`) and its argmax is
scored against the ground truth next to the winner-takes-all disparity of the same post-SGM volume, so the logs
show what the GDN adds over WTA. The reflective confidence is scored by its ROC-AUC (correct = error at most
``val_threshold``) and by a reliability diagram against the reflective label; the pictures (disparity maps,
confidence histogram, reliability diagram) are drawn by the callbacks
(:class:`~stereo_lightning.callbacks.LogDisparityImages`, :class:`~stereo_lightning.callbacks.LogConfidence`).
The refinement steps after selection (left-right check, interpolation, sub-pixel, filters) need both views and
run in ``stereo-lightning test`` / ``predict`` (``configs/mb_mccnn_fast_gdn.yaml``), not in this validation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import Tensor
from torchmetrics import MetricCollection
from typing_extensions import override

from stereo_lightning.argtypes import NonNegativeInt
from stereo_lightning.checks import check_positive_int
from stereo_lightning.errors import InputError
from stereo_lightning.losses.gdn import ReflectiveLoss
from stereo_lightning.metrics import BadPixelRate, EndPointError
from stereo_lightning.metrics.calibration import CalibrationBins
from stereo_lightning.metrics.confidence import roc_auc
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.reporting import threshold_key
from stereo_lightning.tasks.base import MaskName, StereoTask, batch_mask, pair_id, resolve_mask

__all__ = ["GDNTask"]

_WTA = "val_wta"  # key of the winner-takes-all collection (a "mask" of the val stage for log_stage_metrics)


def _default_optimizer(params: Any) -> torch.optim.Optimizer:
    # The authors' GDN trainer: SGD, Nesterov momentum 0.9, weight decay 1e-4, lr 0.002 (the paper says 0.003).
    return torch.optim.SGD(params, lr=2e-3, momentum=0.9, nesterov=True, weight_decay=1e-4)


def _default_scheduler(optimizer: torch.optim.Optimizer) -> torch.optim.lr_scheduler.LRScheduler:
    # lr / 10 from the 12th (1-indexed) epoch: milestone 11 with Lightning's 0-indexed epochs.
    return torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=[11], gamma=0.1)


class GDNTask(StereoTask):
    """Train a :class:`~stereo_lightning.models.gdn.GlobalDisparityNetwork` on cost patches.

    Logged: ``train/loss``, ``train/nll``, ``train/bce``, ``train/label_rate`` (the rate of positive reflective
    labels), ``train/acc1`` / ``train/acc3`` (argmax within 1 / 3 px); on validation ``val/bad`` (the monitored
    error of the GDN disparity, ``val_threshold`` px, ``val_mask`` pixels, in percent), ``val/bad<N>``,
    ``val/epe``, the same for winner-takes-all as ``val/wta_bad`` ..., ``val/conf_auc`` (mean per-image ROC-AUC
    of the reflective confidence) and ``val/ece`` (expected calibration error against the reflective label).

    Args:
        network: the GDN (``num_disp`` = the data's ``D``).
        loss: the reflective loss; default the code's weights (0.85 NLL with {1, 4, 10, 10, 4, 1}/30 + 0.15 BCE).
        optimizer: optimizer factory; default SGD, Nesterov momentum 0.9, weight decay 1e-4, lr 0.002 (the
            authors' code; the paper states 0.003: ``--model.optimizer.init_args.lr 0.003``).
        lr_scheduler: scheduler factory (per epoch); default lr / 10 from the 12th epoch.
        val_threshold: error threshold in pixels of ``val/bad`` and of the confidence ROC-AUC.
        val_mask: ``"noc"`` (non-occluded ground truth) or ``"all"``.
        extra_thresholds: more thresholds logged as ``val/bad<N>``.
        calibration_bins: bins of the reliability diagram.
        num_logged_images: validation pairs whose disparity / error pictures are kept for the image callback.
    """

    monitor = "val/bad"
    mode = "min"

    def __init__(
        self,
        network: GlobalDisparityNetwork,
        loss: ReflectiveLoss | None = None,
        optimizer: OptimizerCallable = _default_optimizer,
        lr_scheduler: LRSchedulerCallable = _default_scheduler,
        val_threshold: float = 3.0,
        val_mask: Literal["noc", "all", "nonocc", "valid"] = "noc",
        extra_thresholds: Sequence[float] = (1.0, 2.0),
        calibration_bins: int = 10,
        num_logged_images: NonNegativeInt = 2,
    ) -> None:
        super().__init__(num_logged_images=num_logged_images)
        self.save_plain_hyperparameters()
        if not isinstance(network, GlobalDisparityNetwork):
            raise TypeError(f"GDNTask: network must be a GlobalDisparityNetwork, got {type(network).__name__}")
        self.network = network
        self.loss = loss if loss is not None else ReflectiveLoss()
        self.optimizer_factory = optimizer
        self.scheduler_factory = lr_scheduler
        self.val_threshold = float(val_threshold)
        self.val_mask: MaskName = resolve_mask(val_mask, "GDNTask")
        self.thresholds = sorted({self.val_threshold, *(float(t) for t in extra_thresholds)})
        metrics: dict[str, Any] = {"bad": BadPixelRate(self.val_threshold)}
        for t in self.thresholds:
            metrics[threshold_key(t)] = BadPixelRate(t)
        metrics["epe"] = EndPointError()
        self.configure_metrics(metrics, stages=("val",))
        # The same metrics for winner-takes-all, logged as val/wta_<name> by log_stage_metrics("val").
        self.metrics[_WTA] = self.stage_metrics("val").clone(prefix="val/wta_")
        self.calibration = CalibrationBins(check_positive_int(calibration_bins, "calibration_bins", "GDNTask", 1))
        #: Per-image ROC-AUC of the reflective confidence in the current validation epoch.
        self.confidence_aucs: list[float] = []
        #: Confidences of the current validation epoch's pixels (a bounded sample) for the histogram callback.
        self.confidence_sample: list[Tensor] = []
        #: The last validation epoch's reliability diagram (``CalibrationBins.compute()``).
        self.reliability: dict[str, Tensor] | None = None

    @override
    def setup(self, stage: str) -> None:
        """Check that the data's ``num_disp`` is the network's before any work."""
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        data_disp = getattr(datamodule, "num_disp", None)
        if data_disp is not None and int(data_disp) != self.network.num_disp:
            raise InputError(f"GDNTask: the data module serves num_disp={data_disp} disparity planes but the network "
                             f"has num_disp={self.network.num_disp}; set both to the same D")

    # ------------------------------------------------------------------ training
    @override
    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        """Loss of one batch of tiles or patches; logs both loss terms, the label rate and the accuracies."""
        disp = batch["disp"]
        if disp.dim() == 3:  # dense tiles: every sample pixel of the tile
            pixels = disp >= 0
            if not bool(pixels.any()):
                raise InputError("GDNTask: a training batch of tiles holds no sample pixel (disp >= 0)")
            out = self.network.forward_tiles(batch["cost"], pixels)
            target = disp[pixels]
        else:
            out = self.network(batch["cost"])
            target = disp
        terms = self.loss(out, target)
        loss = terms["loss"]
        if not torch.isfinite(loss):
            raise FloatingPointError(f"GDNTask: non-finite loss {float(loss)} at step {self.global_step}")
        batch_size = int(target.shape[0])
        self.log("train/loss", loss, prog_bar=True, batch_size=batch_size)
        for key, name in (("nll", "nll"), ("bce", "bce"), ("label_rate", "label_rate"), ("accuracy_1px", "acc1"),
                          ("accuracy_3px", "acc3")):
            self.log(f"train/{name}", terms[key], batch_size=batch_size)
        return loss

    # ------------------------------------------------------------------ validation
    @override
    def on_validation_epoch_start(self) -> None:
        """Reset the per-epoch confidence state."""
        super().on_validation_epoch_start()
        self.calibration.reset()
        self.confidence_aucs = []
        self.confidence_sample = []

    @override
    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        """Score the GDN and WTA disparities of one whole validation volume and its reflective confidence."""
        cost = batch["cost"]
        max_disp = int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
        out = self.network.select(cost, max_disp=max_disp)
        disp, confidence = out["disp"], out["confidence"]
        # WTA of the same volume: the input is 1 - tanh(C), so the lowest cost is the largest input value.
        wta = cost[:, :max_disp].argmax(dim=1, keepdim=True).float()
        target = batch["disp"].float()
        mask = batch_mask(batch, self.val_mask).bool()
        self.update_metrics("val", disp, target, mask)
        wta_metrics = self.metrics[_WTA]
        assert isinstance(wta_metrics, MetricCollection)
        wta_metrics.update(pred=wta, target=target, valid=mask)
        error = (disp - target).abs()[:, 0]
        evaluated = mask & (target[:, 0] > 0)
        if bool(evaluated.any()):
            self.confidence_aucs.append(float(roc_auc(confidence[:, 0], error <= self.val_threshold, evaluated)))
            self.calibration.update(confidence[:, 0][evaluated], error[evaluated] <= 1.0)
            picked = confidence[:, 0][evaluated]
            step = max(1, picked.numel() // 20000)
            self.confidence_sample.append(picked[::step].detach().float().cpu())
        self.keep_image_example({"id": pair_id(batch), "left": batch["left"][0] if "left" in batch else None,
                                 "disp": disp[0], "target": target[0], "mask": mask[0], "max_disp": max_disp,
                                 "confidence": confidence[0]})

    @override
    def on_validation_epoch_end(self) -> None:
        """Log the error rates, the confidence AUC and the calibration error; keep the reliability diagram."""
        self.log_stage_metrics("val", prog_bar=("val/bad",))
        if self.confidence_aucs:
            finite = [a for a in self.confidence_aucs if a == a]
            if finite:
                self.log("val/conf_auc", sum(finite) / len(finite), sync_dist=True)
        reliability = self.calibration.compute()
        if float(reliability["count"].sum()) > 0:
            self.log("val/ece", reliability["ece"], sync_dist=True)
        self.reliability = {k: v.detach().cpu() for k, v in reliability.items()}
        self.calibration.reset()
