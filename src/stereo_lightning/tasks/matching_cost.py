"""Training a matching-cost network on patch pairs, validating it on full images."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Literal

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import Tensor, nn

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.data.transforms import normalize_image
from stereo_lightning.metrics import BadPixelRate, EndPointError
from stereo_lightning.metrics.functional import bad_pixel_rate_per_image, end_point_error_per_image
from stereo_lightning.models.layers import LambdaScale
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.disparity import winner_takes_all
from stereo_lightning.reporting import threshold_key
from stereo_lightning.tasks.base import StereoTask, batch_mask, pair_id, resolve_mask


def _default_optimizer(params: Any) -> torch.optim.Optimizer:
    # The authors' trainer: SGD, Nesterov, momentum 0.9, dampening 0, weight decay 1e-4.
    return torch.optim.SGD(params, lr=3e-3, momentum=0.9, nesterov=True, weight_decay=1e-4)


def _default_scheduler(optimizer: torch.optim.Optimizer) -> torch.optim.lr_scheduler.LRScheduler:
    # The reference divides the learning rate by 10 when its 1-indexed epoch counter reaches 12,
    # i.e. from the 12th epoch on: milestone 11 with 0-indexed epochs.
    return torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=[11], gamma=0.1)


class MatchingCostTask(StereoTask):
    """Train a :class:`~stereo_lightning.models.matching.base.MatchingNetwork` on positive/negative patch pairs.

    Training batches are ``{"left", "pos", "neg"}`` patch tensors ``(B, C, p, p)`` (one left patch, its matching and
    its non-matching right patch). Validation batches are full :class:`~stereo_lightning.types.StereoSample` pairs:
    the task normalises both images, computes the full-image cost volume with the network's inference mode and
    scores the winner-takes-all disparity with the reference code's error (fraction of GT pixels off by more than
    ``val_threshold``; 3 px on KITTI's NOC mask, 1 px on half-size Middlebury), averaged over images. ``test``
    scores the same way (``stereo-lightning evaluate`` runs it) and keeps one row per pair in :attr:`pair_rows`.

    Args:
        network: the matching-cost network.
        loss: a matching loss taking the network outputs of the positive and of the negative pairs and returning a
            dict with a ``"loss"`` entry (``HingeLoss``, ``BCELoss``, ``HybridLoss``).
        optimizer: optimizer factory; default SGD with Nesterov momentum 0.9, weight decay 1e-4, lr 0.003
            (λ-ResMatch accurate; use 0.002 for the fast networks).
        lr_scheduler: scheduler factory (stepped per epoch); default divides the rate by 10 from the 12th epoch.
        val_threshold: error threshold in pixels of the monitored validation metric ``val/bad``.
        val_mask: ``"noc"`` scores non-occluded GT only (KITTI ``disp_noc``), ``"all"`` every GT pixel (the old
            spellings ``"nonocc"`` / ``"valid"`` are accepted).
        extra_thresholds: more bad-N thresholds logged as ``val/bad<N>``.
        val_chunk: disparities per chunk of the validation cost volume (bounds memory); ``None`` lets the network
            choose.
        num_logged_images: number of validation pairs (the first ones, a fixed set) whose disparity and error
            images are kept for :class:`~stereo_lightning.callbacks.LogDisparityImages`.
        skip_loss_above: batches whose loss is at least this are skipped, as in the reference trainer (which
            also aborts on NaN: a non-finite loss raises).
        lambda_weight_decay: apply the optimizer's weight decay to the λ shortcut weights too (the reference
            code's behaviour); ``False`` follows the paper ("no regularization is applied to this term").
    """

    monitor = "val/bad"
    mode = "min"

    def __init__(
        self,
        network: MatchingNetwork,
        loss: nn.Module,
        optimizer: OptimizerCallable = _default_optimizer,
        lr_scheduler: LRSchedulerCallable = _default_scheduler,
        val_threshold: float = 3.0,
        val_mask: Literal["noc", "all", "nonocc", "valid"] = "noc",
        extra_thresholds: Sequence[float] = (1.0, 2.0),
        val_chunk: PositiveInt | None = None,
        num_logged_images: NonNegativeInt = 2,
        skip_loss_above: float = 100.0,
        lambda_weight_decay: bool = True,
    ) -> None:
        super().__init__(num_logged_images=num_logged_images)
        self.save_plain_hyperparameters()
        self.network = network
        self.loss = loss
        self.optimizer_factory = optimizer
        self.scheduler_factory = lr_scheduler
        self.val_mask = resolve_mask(val_mask, "MatchingCostTask")
        metrics: dict[str, Any] = {"bad": BadPixelRate(threshold=val_threshold)}
        metrics.update({threshold_key(t): BadPixelRate(threshold=t) for t in extra_thresholds if t != val_threshold})
        metrics["epe"] = EndPointError()
        self.configure_metrics(metrics)

    # ------------------------------------------------------------------ training
    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor | None:
        """One step on a batch of (left, positive, negative) patches."""
        left, pos, neg = batch["left"], batch["pos"], batch["neg"]
        b = left.shape[0]
        # One forward pass over both pairs: the description net sees each left patch twice, which is cheaper than
        # two passes with half-size batches on every device we measured.
        out = self.network(torch.cat([left, left]), torch.cat([pos, neg]))
        out_pos = {k: v[:b] for k, v in out.items()}
        out_neg = {k: v[b:] for k, v in out.items()}
        terms = self.loss(out_pos, out_neg)
        loss = terms["loss"]
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite training loss at step {self.global_step}: {loss.item()}")
        with torch.no_grad():
            cost_pos = self.network.pair_cost(out_pos)
            cost_neg = self.network.pair_cost(out_neg)
            accuracy = (cost_pos < cost_neg).float().mean()
        self.log_dict({f"train/{k}": v.detach() for k, v in terms.items() if k != "loss"}, batch_size=b)
        self.log("train/loss", loss.detach(), prog_bar=True, batch_size=b)
        self.log("train/patch_acc", accuracy, prog_bar=True, batch_size=b)
        if loss.item() >= self.hparams["skip_loss_above"]:
            return None
        return loss

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        """Log every learnable λ and each outer block's λ0 + λ1·λ2 (the paper's appendix figure)."""
        # Trainer.log_every_n_steps is set by Lightning's logger connector, not declared on the class.
        every = max(int(self.trainer.log_every_n_steps), 1)  # type: ignore[attr-defined]
        if self.global_step % every != 0:
            return
        values = {f"lambda/{k}": v for k, v in self.network.lambda_values().items()}
        values.update({f"lambda_outer/{k}": v for k, v in self.network.outer_lambda_products().items()})
        if values:
            self.log_dict(values, on_step=True, on_epoch=False)

    # ---------------------------------------------------------------- validation
    def predict_disparity(self, left: Tensor, right: Tensor, max_disp: int) -> tuple[Tensor, Tensor]:
        """Winner-takes-all disparity of one normalised-or-raw pair.

        Args:
            left: ``(B, C, H, W)`` image in ``[0, 1]`` (normalised here, image by image).
            right: ``(B, C, H, W)``.
            max_disp: exclusive disparity bound.

        Returns:
            ``(disp, cost_left)``: ``(B, 1, H, W)`` disparity and the ``(B, D, H, W)`` left cost volume.
        """
        cost_left, _ = self.network.cost_volume(
            normalize_image(left), normalize_image(right), max_disp, chunk=self.hparams["val_chunk"]
        )
        return winner_takes_all(cost_left), cost_left

    def _score(self, batch: dict[str, Any], stage: str) -> dict[str, Any]:
        """Full-image cost volume, WTA and error of one pair; returns the pair's row (``disp`` included)."""
        if "disp" not in batch:
            raise ValueError(f"MatchingCostTask: {stage} pair {pair_id(batch)!r} has no ground truth")
        max_disp = int(torch.as_tensor(batch["max_disp"]).max())
        start = time.perf_counter()
        disp, _ = self.predict_disparity(batch["left"], batch["right"], max_disp)
        seconds = time.perf_counter() - start
        mask = batch_mask(batch, self.val_mask)
        target = batch["disp"]
        self.update_metrics(stage, disp, target, mask)
        self.keep_image_example({"id": pair_id(batch), "left": batch["left"][0], "disp": disp[0],
                                 "target": target[0], "mask": mask[0], "max_disp": max_disp})
        threshold = float(self.hparams["val_threshold"])
        row = {"id": pair_id(batch),
               "bad": 100.0 * float(bad_pixel_rate_per_image(disp, target, mask, threshold).mean()),
               "epe": float(end_point_error_per_image(disp, target, mask).mean()), "seconds": seconds}
        self.pair_rows.append(row)
        return {**row, "disp": disp}

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        """Full-image cost volume, WTA and error of one validation pair."""
        self._score(batch, "val")

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, Any]:
        """Score one pair like :meth:`validation_step`: its row (``id``, ``bad``, ``epe``, ``seconds``) and ``disp``."""
        return self._score(batch, "test")

    def on_validation_epoch_end(self) -> None:
        """Log the bad-pixel rates (in percent, like the paper's tables) and the end-point error."""
        self.log_stage_metrics("val", prog_bar=("val/bad",))

    def on_test_epoch_end(self) -> None:
        """Log the test bad-pixel rates and end-point error."""
        self.log_stage_metrics("test")

    # ---------------------------------------------------------------- optimiser
    def configure_optimizers(self) -> Any:
        """Optimizer and per-epoch scheduler from the injected factories."""
        params: Any = self.parameters()
        if not self.hparams["lambda_weight_decay"]:
            lambdas = [m.weight for m in self.network.modules() if isinstance(m, LambdaScale)]
            ids = {id(p) for p in lambdas}
            others = [p for p in self.parameters() if id(p) not in ids]
            params = [{"params": others}, {"params": lambdas, "weight_decay": 0.0}]
        optimizer = self.optimizer_factory(params)
        scheduler = self.scheduler_factory(optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters (used in logs and the benchmark)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


__all__ = ["MatchingCostTask", "count_parameters"]
