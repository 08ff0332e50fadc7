"""Training a matching-cost network on patch pairs, validating it on full images."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Literal

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import Tensor, nn
from torchmetrics import MetricCollection
from typing_extensions import override

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.checks import check_choice
from stereo_lightning.data.transforms import normalize_image
from stereo_lightning.errors import InputError
from stereo_lightning.metrics import BadPixelRate, EndPointError
from stereo_lightning.metrics.functional import bad_pixel_rate_per_image, end_point_error_per_image
from stereo_lightning.models.layers import LambdaScale, he_init_
from stereo_lightning.models.loading import PRETRAINED_NAMES, load_matching_network
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.disparity import winner_takes_all
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.postprocess.presets import PresetVariant, canonical_preset_name
from stereo_lightning.reporting import threshold_key
from stereo_lightning.tasks.base import MASKS, StereoTask, batch_mask, pair_id, resolve_mask
from stereo_lightning.tasks.precision import (
    TRAINING_PRECISIONS,
    TrainingPrecision,
    apply_channels_last,
    autocast_context,
    resolve_training_precision,
)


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
        init_weights: start ``fit`` from these weights instead of the random initialisation: a
            ``MatchingCostTask`` checkpoint (``.ckpt``; its ``network.*`` weights must fit ``network``) or a
            pretrained name (``mccnn_fast_mb``, ``mccnn_acrt_mb``: the CNES MC-CNN Middlebury weights, for an
            ``MCCNNFast`` / ``MCCNNAccurate`` of the same shape). Loaded once when ``fit`` starts from scratch
            (a resumed run, ``--ckpt_path``, keeps its own weights), so a checkpoint of the fine-tuned task loads
            without the source file.
        val_pipeline: also score every validation pair through the whole post-processing chain of this
            :class:`~stereo_lightning.postprocess.StereoPipeline` preset (``middlebury_fast``, ``kitti2015_accurate``,
            ...): both volumes, CBCA / SGM, left-right check, refinement, as ``stereo-lightning test`` does, logged as
            ``val/pipeline_bad<t>`` (every ground-truth pixel) and ``val/pipeline_bad<t>_noc`` for each of
            ``val_pipeline_thresholds``. ``None``: winner-takes-all only.
        val_pipeline_variant: the preset's variant (``"ours"``: with the left-right check on every dataset;
            ``"parity"``: the reference code's Middlebury processing).
        val_pipeline_thresholds: bad-pixel thresholds of the pipeline scores.
        precision: compute precision of training and validation: ``"auto"`` (bfloat16 autocast and channels-last
            where the device runs bfloat16 natively: CUDA with bf16 support, CPUs with AVX-512-BF16 or AMX; float32
            elsewhere), ``"bf16"`` or ``"fp32"``.
        channels_last: train with channels-last weights and patches (``None``: with bfloat16 only). On the AVX2
            CPU of docs/training.md it also speeds float32 training up (1.3-2x for MC-CNN fast, 11x11 patches).
        weight_init: random initialisation of the network's convolutions and linear layers: ``"torch7"`` (the
            reference code's Torch-7 default, as the network is built) or ``"he"`` (He et al. 2015; biases zero),
            with which plain stacks such as MC-CNN accurate leave the BCE plateau sooner under SGD
            (docs/training.md; not for residual towers, which it makes diverge: docs/ablation.md). Drawn when the
            task is built, so ``seed_everything`` fixes it; ``init_weights`` and a resumed checkpoint replace it.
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
        init_weights: str | None = None,
        val_pipeline: str | None = None,
        val_pipeline_variant: PresetVariant = "ours",
        val_pipeline_thresholds: Sequence[float] = (1.0, 2.0, 3.0, 4.0),
        precision: TrainingPrecision = "auto",
        channels_last: bool | None = None,
        weight_init: Literal["torch7", "he"] = "torch7",
    ) -> None:
        super().__init__(num_logged_images=num_logged_images)
        self.save_plain_hyperparameters()
        if weight_init not in _WEIGHT_INITS:
            raise InputError(f"MatchingCostTask: weight_init must be one of {sorted(_WEIGHT_INITS)}, "
                             f"got {weight_init!r}")
        self.network = network
        if weight_init == "he":
            he_init_(self.network)  # "torch7" is how the networks are built
        self.init_weights = _check_init_weights(init_weights)
        # Held in a tuple, not registered as a submodule: the pipeline is configuration, not checkpointed state.
        self._val_pipeline: tuple[StereoPipeline, ...] = ()
        if val_pipeline is not None:
            self._val_pipeline = (StereoPipeline.preset(canonical_preset_name(val_pipeline), val_pipeline_variant),)
        self.pipeline_thresholds = [float(t) for t in val_pipeline_thresholds]
        self.pipeline_metrics = nn.ModuleDict({
            mask: MetricCollection({threshold_key(t): BadPixelRate(threshold=t) for t in self.pipeline_thresholds},
                                   prefix="val/pipeline_", postfix="" if mask == "all" else f"_{mask}",
                                   compute_groups=False)
            for mask in MASKS
        } if self._val_pipeline else {})
        # resolved against the device at fit start
        self.precision_choice = check_choice(precision, TRAINING_PRECISIONS, "precision", "MatchingCostTask")
        self.channels_last_choice = channels_last
        self._bf16 = False
        self._channels_last = False
        self.loss = loss
        self.optimizer_factory = optimizer
        self.scheduler_factory = lr_scheduler
        self.val_mask = resolve_mask(val_mask, "MatchingCostTask")
        metrics: dict[str, Any] = {"bad": BadPixelRate(threshold=val_threshold)}
        metrics.update({threshold_key(t): BadPixelRate(threshold=t) for t in extra_thresholds if t != val_threshold})
        metrics["epe"] = EndPointError()
        self.configure_metrics(metrics)

    @property
    def val_pipeline(self) -> StereoPipeline | None:
        """The post-processing chain of ``val_pipeline`` (``None``: winner-takes-all validation only)."""
        return self._val_pipeline[0] if self._val_pipeline else None

    @property
    def bf16(self) -> bool:
        """Whether training and validation run in bfloat16 autocast (resolved from ``precision`` at fit start)."""
        return self._bf16

    # ------------------------------------------------------------------ set-up
    @override
    def setup(self, stage: str) -> None:
        """Load ``init_weights`` when ``fit`` starts from scratch and resolve the training precision."""
        if stage == "fit" and self.init_weights is not None and not self._resuming():
            load_init_weights(self.network, self.init_weights)
        self._bf16 = resolve_training_precision(self.precision_choice, self.device)

    def _resuming(self) -> bool:
        trainer = self._trainer
        return trainer is not None and getattr(trainer, "ckpt_path", None) is not None

    @override
    def on_fit_start(self) -> None:
        """Channels-last weights for bfloat16 training (the precision is resolved on the training device)."""
        self._bf16 = resolve_training_precision(self.precision_choice, self.device)
        choice = self.channels_last_choice
        self._channels_last = self._bf16 if choice is None else bool(choice)
        if self._channels_last:
            apply_channels_last(self.network)

    @override
    def on_validation_start(self) -> None:
        """Resolve the precision on the validation device (also for ``validate`` without ``fit``)."""
        self._bf16 = resolve_training_precision(self.precision_choice, self.device)

    # ------------------------------------------------------------------ training
    @override
    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor | None:
        """One step on a batch of (left, positive, negative) patches."""
        left, pos, neg = batch["left"], batch["pos"], batch["neg"]
        b = left.shape[0]
        # One forward pass over both pairs: the description net sees each left patch twice, which is cheaper than
        # two passes with half-size batches on every device we measured.
        lefts, rights = torch.cat([left, left]), torch.cat([pos, neg])
        if self._channels_last:
            lefts = lefts.contiguous(memory_format=torch.channels_last)
            rights = rights.contiguous(memory_format=torch.channels_last)
        with autocast_context(self.device, self._bf16):
            out = self.network(lefts, rights)
        out = {k: v.float() for k, v in out.items()}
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

    @override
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
            normalize_image(left), normalize_image(right), max_disp, chunk=self.hparams["val_chunk"],
            dtype=torch.bfloat16 if self._bf16 else None,
        )
        return winner_takes_all(cost_left), cost_left

    def _score(self, batch: dict[str, Any], stage: str) -> dict[str, Any]:
        """Full-image cost volume, WTA and error of one pair; returns the pair's row (``disp`` included)."""
        if "disp" not in batch:
            raise InputError(f"MatchingCostTask: {stage} pair {pair_id(batch)!r} has no ground truth")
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

    @override
    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        """Full-image cost volume, WTA and error of one validation pair (and the pipeline's, with ``val_pipeline``)."""
        self._score(batch, "val")
        if self.val_pipeline is not None:
            self._score_pipeline(batch, self.val_pipeline)

    def _score_pipeline(self, batch: dict[str, Any], pipeline: StereoPipeline) -> dict[str, float]:
        """Run the whole post-processing chain on one validation pair and update the pipeline metrics."""
        max_disp = int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
        out = pipeline.run_network(self.network, batch["left"], batch["right"], max_disp,
                                   chunk=self.hparams["val_chunk"], dtype=torch.bfloat16 if self._bf16 else None)
        disp, target = out["disp"], batch["disp"]
        scores: dict[str, float] = {}
        for mask in MASKS:
            valid = batch_mask(batch, mask)
            collection = self.pipeline_metrics[mask]
            assert isinstance(collection, MetricCollection)
            collection.update(pred=disp, target=target, valid=valid)
            for t in self.pipeline_thresholds:
                rate = bad_pixel_rate_per_image(disp, target, valid, t).mean()
                scores[f"pipeline_{threshold_key(t)}{'' if mask == 'all' else '_' + mask}"] = 100.0 * float(rate)
        if self.pair_rows:
            self.pair_rows[-1].update(scores)
        return scores

    @override
    def test_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, Any]:
        """Score one pair like :meth:`validation_step`: its row (``id``, ``bad``, ``epe``, ``seconds``) and ``disp``."""
        return self._score(batch, "test")

    @override
    def on_validation_epoch_end(self) -> None:
        """Log the bad-pixel rates (in percent, like the paper's tables) and the end-point error."""
        self.log_stage_metrics("val", prog_bar=("val/bad",))
        for collection in self.pipeline_metrics.values():
            assert isinstance(collection, MetricCollection)
            for name, value in collection.compute().items():
                self.log(name, 100.0 * value, prog_bar=name == "val/pipeline_bad2", sync_dist=True)
            collection.reset()

    @override
    def on_test_epoch_end(self) -> None:
        """Log the test bad-pixel rates and end-point error."""
        self.log_stage_metrics("test")

    # ---------------------------------------------------------------- optimiser
    @override
    def optimizer_parameters(self) -> Any:
        """Every parameter; without ``lambda_weight_decay`` the λ shortcut weights form a group without decay."""
        if self.hparams["lambda_weight_decay"]:
            return self.parameters()
        lambdas = [m.weight for m in self.network.modules() if isinstance(m, LambdaScale)]
        ids = {id(p) for p in lambdas}
        others = [p for p in self.parameters() if id(p) not in ids]
        return [{"params": others}, {"params": lambdas, "weight_decay": 0.0}]


#: ``weight_init`` names.
_WEIGHT_INITS = ("torch7", "he")


def _check_init_weights(source: str | None) -> str | None:
    """``init_weights`` as given.

    The file is checked when ``fit`` loads it, not here, so that a checkpoint of the fine-tuned task loads without it.
    """
    if source is not None and not isinstance(source, str):
        raise TypeError(f"MatchingCostTask: init_weights must be a checkpoint path or a pretrained name "
                        f"({', '.join(PRETRAINED_NAMES)}), got {type(source).__name__}")
    return source


def load_init_weights(network: MatchingNetwork, source: str) -> MatchingNetwork:
    """Fill ``network`` with the weights of a pretrained name or a ``MatchingCostTask`` checkpoint (in place).

    :func:`~stereo_lightning.models.loading.load_matching_network` with the task's name in the messages.

    Raises:
        FileNotFoundError: neither a pretrained name nor an existing file.
        ValueError: weights that do not fit ``network`` (the message lists the mismatches), or a file that holds
            something else (a GDNTask checkpoint, ...).
    """
    return load_matching_network(source, network=network, owner="MatchingCostTask.init_weights")


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters (used in logs and the benchmark)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


__all__ = ["MatchingCostTask", "count_parameters", "load_init_weights"]
