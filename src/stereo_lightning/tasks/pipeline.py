"""Test and predict with a matching-cost network followed by the classical post-processing (:class:`StereoPipeline`).

:class:`PipelineTask` has no training step. Its network is injected (``class_path``), optionally with the weights of
a :class:`~stereo_lightning.tasks.MatchingCostTask` checkpoint, or comes from the pretrained CNES MC-CNN weights
(:func:`~stereo_lightning.models.loading.build_network`, which loads with
:func:`~stereo_lightning.models.loading.load_matching_network`). Its post-processing is an injected
:class:`~stereo_lightning.postprocess.StereoPipeline` whose every argument appears in the config; ``gdn_checkpoint``
makes a trained Global Disparity Network (a ``GDNTask`` checkpoint) the pipeline's disparity selector.
``predict`` returns one disparity map per pair at the size of the images on disk; ``test`` / ``validate`` score
every pair on the ALL (every ground-truth pixel) and NOC (non-occluded) masks, log the means and a per-pair table,
and print the table at the end of ``test``. Before the first pair runs (and before ``predict`` writes anything),
:meth:`PipelineTask.check_pairs` refuses a pair narrower than the border of the network's patch or wider in disparity
than its Global Disparity Network, naming it.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Literal

import torch
import torch.nn.functional as F
from lightning.pytorch.loggers import TensorBoardLogger
from torch import Tensor
from typing_extensions import override

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.checks import check_choice
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.metrics import BadPixelRate, D1Error, Density, EndPointError
from stereo_lightning.models.gdn import Precision, native_bf16
from stereo_lightning.models.loading import PretrainedName, build_network, load_gdn
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.disparity import WinnerTakesAll
from stereo_lightning.postprocess.gdn import GDNSelector, read_refinement
from stereo_lightning.postprocess.limits import disparity_limit, minimum_image_size
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.postprocess.resize import batch_geometry, restore_original_size
from stereo_lightning.reporting import format_metrics_table, pair_metrics, threshold_key, write_rows_json, write_text
from stereo_lightning.tasks.base import MASKS, StereoTask, batch_mask, pair_id
from stereo_lightning.tasks.scene_sizes import check_scenes, scene_max_disp, scene_sizes

__all__ = ["PipelineTask"]

log = logging.getLogger(__name__)

_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
_FN = "PipelineTask"


class _DensityMetric(Density):
    """:class:`~stereo_lightning.metrics.Density` with the ``(pred, target, valid)`` update of the other metrics."""

    def update(self, pred: Tensor, target: Tensor | None = None, valid: Tensor | None = None) -> None:  # type: ignore[override]
        """Count the predicted pixels of ``valid`` (``target`` is not used)."""
        super().update(pred, valid)


def _gdn_selector(pipeline: StereoPipeline, checkpoint: str, precision: Precision | None) -> GDNSelector:
    """The selector of ``gdn_checkpoint``, keeping the options of an injected :class:`GDNSelector`."""
    current = pipeline.selector
    if type(current) is not WinnerTakesAll and not isinstance(current, GDNSelector):
        raise InputError(f"{_FN}: give gdn_checkpoint or a custom pipeline.selector "
                         f"({type(current).__name__}), not both")
    try:
        network = load_gdn(checkpoint, "cpu", precision=precision, owner=_FN)
    except FileNotFoundError as err:
        raise MissingFileError(f"{err}: pass a GDNTask checkpoint (--model.gdn_checkpoint <ckpt>)") from None
    refinement = read_refinement(checkpoint)  # the calibrated confidence refinement, None for older checkpoints
    if isinstance(current, GDNSelector):
        return GDNSelector(network, pad_cost=current.pad_cost, tile_rows=current.tile_rows, border=current.border,
                           restrict_to_volume=current.restrict_to_volume, refinement=refinement)
    return GDNSelector.from_network(network, refinement=refinement)


class PipelineTask(StereoTask):
    """A matching-cost network + :class:`~stereo_lightning.postprocess.pipeline.StereoPipeline`, for test/predict.

    The network comes from, in this order: ``pretrained`` (the CNES MC-CNN Middlebury weights, optionally from
    ``pretrained_path``), loaded into ``network`` when one is injected (the architectures must match); or the
    injected ``network``, whose weights are replaced by those of ``checkpoint`` when given; or, with only a
    ``checkpoint``, the network saved in it.

    Args:
        network: a :class:`~stereo_lightning.models.matching.base.MatchingNetwork`.
        checkpoint: a ``MatchingCostTask`` checkpoint (``.ckpt``) whose ``network.*`` weights are used.
        pretrained: ``"mccnn_fast_mb"`` or ``"mccnn_acrt_mb"``.
        pretrained_path: a weight file in the ``mccnn`` format (default: the one shipped with the package).
        pipeline: the post-processing chain; in YAML a ``class_path: stereo_lightning.postprocess.StereoPipeline``
            with its ``init_args`` (the configs spell out a preset of
            :mod:`~stereo_lightning.postprocess.presets`); from Python e.g.
            ``StereoPipeline.preset("middlebury_accurate")``. Default: ``StereoPipeline()`` (the Middlebury fast
            parameters with the left-right check).
        gdn_checkpoint: a ``GDNTask`` checkpoint (``.ckpt``): its Global Disparity Network
            (:func:`~stereo_lightning.models.loading.load_gdn`) becomes the pipeline's selector
            (:class:`~stereo_lightning.postprocess.gdn.GDNSelector`: disparity = argmax, confidence = the sigmoid
            output, which enables the confidence clause of the left-right check); the pipeline's
            ``right_selector`` / ``confidence_refinement`` say how it serves the right view and whether the clause
            applies (with τ2 / τ3 calibrated in the checkpoint when it has them). A pipeline whose ``selector`` is
            already a ``GDNSelector`` keeps its options (``border``, ``tile_rows``, ...) and gets the checkpoint's
            network; another non-default selector is an error. Every pair's ``max_disp`` must be at most the
            network's ``num_disp`` (checked for every pair before the first runs, :meth:`check_pairs`).
        gdn_precision: compute precision of that network: ``"auto"`` (bfloat16 where the CPU / GPU runs it
            natively, else float32), ``"bf16"``, ``"fp32"``, or ``None`` for the checkpoint's setting.
        dtype: compute dtype of the network: ``"auto"`` (bfloat16 where the network's device runs it natively,
            :func:`~stereo_lightning.models.gdn.native_bf16`: CPUs with AVX512-BF16 / AMX, CUDA compute capability
            8.0 and later, where the MC-CNN towers run 2-3x faster; float32 elsewhere, e.g. on AVX2-only CPUs where
            bfloat16 is emulated and slower), ``"float32"``, ``"bfloat16"``, ``"float16"``, or ``None`` (float32).
            The volumes and the post-processing stay float32.
        chunk: disparities per decision-network step (accurate networks; bounds their memory).
        memory_budget_gb: memory a pair may use, in GiB; ``"auto"`` = free memory of the device; ``None`` = no check.
            A pair over budget fails before its volumes are allocated.
        thresholds: bad-pixel thresholds of the test metrics.
        full_resolution: when the batch holds full-resolution ground truth (``StereoPairDataModule(downscale=2)``),
            score the ×2-upsampled prediction against it (Middlebury protocol); else score at run resolution.
        num_logged_images: pairs whose disparity and error images are kept for
            :class:`~stereo_lightning.callbacks.LogDisparityImages`.
        stage_progress: show the running stage on the progress bar (or log a line per stage without one).
        results_file: write the per-pair rows there (``.json``; ``test`` / ``validate`` also write a ``.md`` table
            next to it); ``predict`` writes one row per pair with its size, ``seconds`` and per-stage ``timings``.
    """

    def __init__(
        self,
        network: MatchingNetwork | None = None,
        checkpoint: str | None = None,
        pretrained: PretrainedName | None = None,
        pretrained_path: str | None = None,
        pipeline: StereoPipeline | None = None,
        gdn_checkpoint: str | None = None,
        gdn_precision: Precision | None = "auto",
        dtype: Literal["auto", "float32", "bfloat16", "float16"] | None = "auto",
        chunk: PositiveInt | None = None,
        memory_budget_gb: float | Literal["auto"] | None = "auto",
        thresholds: list[float] | None = None,
        full_resolution: bool = True,
        num_logged_images: NonNegativeInt = 4,
        stage_progress: bool = True,
        results_file: str | None = None,
    ) -> None:
        super().__init__(num_logged_images=num_logged_images)
        self.save_plain_hyperparameters()
        self.network: MatchingNetwork = build_network(network, checkpoint, pretrained, pretrained_path, _FN)
        if pipeline is not None and not isinstance(pipeline, StereoPipeline):
            raise TypeError(f"{_FN}: pipeline must be a StereoPipeline (e.g. StereoPipeline.preset('mb_fast')), "
                            f"got {type(pipeline).__name__}")
        self.pipeline = pipeline if pipeline is not None else StereoPipeline()
        self.gdn_checkpoint = gdn_checkpoint
        if gdn_checkpoint is not None:
            self.pipeline.selector = _gdn_selector(self.pipeline, gdn_checkpoint, gdn_precision)
        if dtype is not None:
            check_choice(dtype, ("auto", *_DTYPES), "dtype", _FN)
        self.network_dtype = dtype
        self._checked_pairs: Any = None  # the pairs check_pairs last accepted (a data source is checked once)
        self.chunk = chunk
        if memory_budget_gb is not None and memory_budget_gb != "auto" and not float(memory_budget_gb) > 0:
            raise InputError(f"{_FN}: memory_budget_gb must be positive, 'auto' or None, got {memory_budget_gb!r}")
        self.memory_budget_gb = memory_budget_gb
        self.thresholds = [float(t) for t in (thresholds if thresholds is not None else (1.0, 2.0, 3.0, 4.0))]
        self.full_resolution = bool(full_resolution)
        self.stage_progress = bool(stage_progress)
        self.results_file = results_file
        #: Set by :class:`~stereo_lightning.callbacks.DisparityWriter` to receive the left post-SGM volume.
        self.return_cost_volume = False
        #: Set by :class:`~stereo_lightning.callbacks.DisparityWriter` and :class:`~stereo_lightning.api.StereoMatcher`:
        #: the confidence of a prediction: ``None`` the selector's (a GDN's) only; a classic measure's name
        #: (:func:`~stereo_lightning.metrics.prediction.prediction_confidence`) that measure; ``"auto"`` the
        #: selector's, else PKRN.
        self.confidence_measure: str | None = None
        metrics: dict[str, Any] = {threshold_key(t): BadPixelRate(threshold=t) for t in self.thresholds}
        metrics.update({"d1": D1Error(), "epe": EndPointError(), "density": _DensityMetric()})
        self.configure_metrics(metrics, masks=MASKS)

    # -------------------------------------------------------------------------------------------- running
    @property
    def compute_dtype(self) -> torch.dtype | None:
        """The network's compute dtype on its current device (``None``: float32); resolves ``dtype="auto"``."""
        if self.network_dtype is None:
            return None
        if self.network_dtype == "auto":
            return torch.bfloat16 if native_bf16(next(self.network.parameters()).device) else None
        return _DTYPES[self.network_dtype]

    def _budget(self) -> int | Literal["auto"] | None:
        if self.memory_budget_gb is None or self.memory_budget_gb == "auto":
            return self.memory_budget_gb
        return int(float(self.memory_budget_gb) * 2**30)

    def _stage_callback(self, name: str) -> Any:
        if not self.stage_progress:
            return None
        bar = None
        trainer = self._trainer
        if trainer is not None:
            progress = trainer.progress_bar_callback
            stage = trainer.state.stage
            name = {"predict": "predict_progress_bar", "test": "test_progress_bar",
                    "validate": "val_progress_bar"}.get(getattr(stage, "value", ""), "")
            try:
                bar = getattr(progress, name, None) if progress is not None and name else None
            except (TypeError, AttributeError):  # the bar of another loop, or not created yet
                bar = None
            if bar is not None and not hasattr(bar, "set_postfix_str"):
                bar = None

        def callback(stage: str, seconds: float | None) -> None:
            if bar is not None:
                bar.set_postfix_str(f"{name}: {stage}" + ("" if seconds is None else f" {seconds:.1f}s"),
                                    refresh=True)
            elif seconds is not None:
                log.info("%s: %s %.2f s", name, stage, seconds)

        return callback

    def _size_problem(self, name: str, run_size: tuple[int, int], downscale: int = 1) -> str | None:
        """Why a pair of ``run_size`` (H, W) is too small for the pipeline, starting with ``name``; else ``None``."""
        height, width, reason = minimum_image_size(self.network)
        if run_size[0] >= height and run_size[1] >= width:
            return None
        on_disk = "" if downscale == 1 else f" as run ({width * downscale} on disk)"
        return f"{name}: this pipeline needs images at least {width} pixels wide{on_disk}, as {reason}"

    def _too_wide(self, name: str, max_disp: int) -> str | None:
        limit = disparity_limit(self.pipeline)
        if limit is None or max_disp <= limit:
            return None
        source = self.gdn_checkpoint if self.gdn_checkpoint is not None else "pipeline.selector"
        return (f"pair {name!r} has max_disp {max_disp} but the Global Disparity Network ({source}) scores "
                f"num_disp={limit}: use a network trained for at least {max_disp} disparities, or leave this pair out "
                "(e.g. --data.include / --data.exclude)")

    def check_pairs(self, pairs: Any) -> None:
        """Check every pair of a data source against the pipeline before the first runs (``setup`` calls it).

        Every image must be wider than the border of the network's patch
        (:func:`~stereo_lightning.postprocess.limits.minimum_image_size`) and every ``max_disp`` must be at most the
        Global Disparity Network's ``num_disp`` (the bound of a pair known only from its ground truth is read for
        that). The sizes come from the image headers (:func:`~stereo_lightning.tasks.scene_sizes.scene_sizes`); a
        source without file records (generated pairs) is checked pair by pair in :meth:`run_pair` instead.

        Args:
            pairs: a pair data module's ``pairs`` (or a dataset with records).

        Raises:
            InputError: one line naming the first pair refused (its file and the minimum size, or its
                ``max_disp`` and the network's ``num_disp``) and the count of the others.
        """
        scenes = scene_sizes(pairs)
        if scenes is None:
            return
        self._checked_pairs = None
        check_scenes(scenes, lambda scene: self._size_problem(scene.describe(), scene.run_size, scene.downscale), _FN)
        if disparity_limit(self.pipeline) is not None:
            check_scenes(scenes, lambda scene: self._too_wide(scene.id, scene_max_disp(pairs, scene)), _FN)
        self._checked_pairs = pairs

    @override
    def setup(self, stage: str) -> None:
        """Check every pair of the data module (:meth:`check_pairs`) before the first runs and anything is written."""
        trainer = self._trainer
        datamodule = getattr(trainer, "datamodule", None) if trainer is not None else None
        pairs = getattr(datamodule, "pairs", None)
        if stage in ("test", "validate", "predict") and pairs is not None and pairs is not self._checked_pairs:
            self.check_pairs(pairs)  # once: the CLI checks the same pairs before it builds the trainer

    def run_pair(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Run the network and the pipeline on one batch (one pair); returns :meth:`StereoPipeline.run_network`'s."""
        left, right = batch["left"], batch["right"]
        if left.shape[0] != 1:
            raise InputError(f"PipelineTask: batches hold one pair (images differ in size), got {left.shape[0]}")
        max_disp = int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
        name = pair_id(batch)
        size = (int(left.shape[-2]), int(left.shape[-1]))
        too_small = self._size_problem(f"pair {name!r} is {size[0]}x{size[1]} (H x W) as run", size)
        if too_small is not None:
            raise InputError(f"{_FN}: {too_small}")
        too_wide = self._too_wide(name, max_disp)
        if too_wide is not None:
            raise InputError(f"{_FN}: {too_wide}")
        return self.pipeline.run_network(self.network, left, right, max_disp, chunk=self.chunk,
                                         dtype=self.compute_dtype, memory_budget=self._budget(),
                                         stage_callback=self._stage_callback(name))

    @override
    def forward(self, left: Tensor, right: Tensor, max_disp: int) -> Tensor:
        """``(1, 1, H, W)`` disparity of images in ``[0, 1]`` (no resizing)."""
        return self.run_pair({"left": left, "right": right, "max_disp": max_disp, "id": ["pair"]})["disp"]

    @override
    def predict_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        """Disparity (and confidence) of one pair at the size of its images on disk.

        Returns:
            ``id``, ``disp`` ``(1, H, W)`` float32 on CPU (NaN where nothing was predicted, e.g. cropped rows),
            ``confidence`` (same shape; the selector's, else the classic :attr:`confidence_measure` when set) or
            ``None``, ``confidence_measure`` (``"selector"``, the classic measure's name or ``None``), ``labels``
            (``(H, W)`` int8 left-right classes, 0 correct, 1 mismatch, 2 occlusion, -1 not predicted; ``None``
            without the check), ``max_disp``, ``seconds``, ``timings`` and, when
            :attr:`return_cost_volume` is set, ``cost_volume``: the left post-SGM volume ``(D, h, w)`` float16 at
            run resolution.
        """
        out = self.run_pair(batch)
        orig, crop_top, downscale = batch_geometry(batch, out["disp"])
        disp = restore_original_size(out["disp"], orig, crop_top, downscale)
        conf, measure = out["confidence"], self.confidence_measure
        if measure == "auto":
            measure = None if conf is not None else "pkrn"
        if measure is not None:
            from stereo_lightning.metrics.prediction import prediction_confidence

            start = time.perf_counter()
            conf = prediction_confidence(measure, out["cost_left"], out["disp"])
            out["timings"]["confidence"] = time.perf_counter() - start
        if conf is not None:
            conf = F.interpolate(conf.float(), size=(orig[0] - crop_top, orig[1]), mode="nearest")
            conf = restore_original_size(conf, orig, crop_top, 1)
        labels = out["labels"]
        if labels is not None:  # -1 where nothing was predicted (cropped rows)
            labels = F.interpolate(labels.unsqueeze(1).float(), size=(orig[0] - crop_top, orig[1]), mode="nearest")
            labels = restore_original_size(labels, orig, crop_top, 1, fill=-1.0)[0, 0].to(torch.int8).cpu()
        result: dict[str, Any] = {
            "id": pair_id(batch),
            "disp": disp[0].float().cpu(),
            "confidence": None if conf is None else conf[0].float().cpu(),
            "confidence_measure": measure or ("selector" if conf is not None else None),
            "labels": labels,
            "max_disp": int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0]) * downscale,
            "seconds": float(out["timings"]["total"]),
            "timings": dict(out["timings"]),
        }
        if self.return_cost_volume:
            result["cost_volume"] = out["cost_left"][0].to(torch.float16).cpu()
        if self.results_file is not None:
            self.pair_rows.append({"id": result["id"], "height": int(disp.shape[-2]), "width": int(disp.shape[-1]),
                                   "max_disp": result["max_disp"], "seconds": result["seconds"],
                                   "timings": {k: round(v, 4) for k, v in out["timings"].items()}})
        return result

    @override
    def on_predict_epoch_start(self) -> None:
        """Forget the rows of a previous run."""
        self._start_epoch()

    @override
    def on_predict_epoch_end(self) -> None:
        """Write the per-pair timing rows to :attr:`results_file` (when set)."""
        if self.results_file is not None and self.global_rank == 0:
            write_rows_json(Path(self.results_file), self.pair_rows)

    # -------------------------------------------------------------------------------------------- scoring
    def _score(self, batch: dict[str, Any], stage: str) -> None:
        if "disp" not in batch:
            raise InputError(f"{_FN}.{stage}: pair {pair_id(batch)!r} has no ground truth; use predict, or "
                             "a data source with ground truth")
        out = self.run_pair(batch)
        disp = out["disp"]
        prefix = ""
        downscale = int(torch.as_tensor(batch.get("downscale", 1)).reshape(-1)[0])
        if self.full_resolution and "full_disp" in batch:
            prefix = "full_"
            disp = F.interpolate(disp, size=tuple(batch["full_disp"].shape[-2:]), mode="nearest") * downscale
        target = batch[f"{prefix}disp"]
        masks = {mask: batch_mask(batch, mask, prefix) for mask in MASKS}
        for mask, valid in masks.items():
            self.update_metrics(stage, disp, target, valid, mask)
        max_disp = int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
        row: dict[str, Any] = {"id": pair_id(batch), "height": int(disp.shape[-2]), "width": int(disp.shape[-1]),
                               "max_disp": max_disp, "seconds": float(out["timings"]["total"])}
        row.update(pair_metrics(disp, target, masks["all"], masks["noc"], self.thresholds))
        row["timings"] = {k: round(v, 4) for k, v in out["timings"].items()}
        self.pair_rows.append(row)
        self.keep_image_example({"id": row["id"], "disp": disp[0], "target": target.reshape(1, *target.shape[-2:]),
                                 "mask": masks["all"].reshape(target.shape[-2:]), "max_disp": max_disp * downscale})

    @override
    def test_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> None:
        """Score one pair (ALL and NOC masks)."""
        self._score(batch, "test")

    @override
    def validation_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> None:
        """Score one pair (ALL and NOC masks)."""
        self._score(batch, "val")

    def _epoch_end(self, stage: str) -> str:
        self.log_stage_metrics(stage)
        table = "\n\n".join(format_metrics_table(self.pair_rows, self.thresholds, mask,
                                                 title=f"**{stage}: {mask.upper()} pixels** (rates in %)")
                            for mask in MASKS)
        for lg in self.loggers or []:
            if isinstance(lg, TensorBoardLogger) and self.global_rank == 0:
                lg.experiment.add_text(f"{stage}/pairs", table, self.global_step)
        if self.results_file is not None and self.global_rank == 0:
            path = Path(self.results_file)
            write_rows_json(path, self.pair_rows)
            write_text(path.with_suffix(".md"), table + "\n")
        return table

    @override
    def on_test_epoch_end(self) -> None:
        """Log the mean metrics and print the per-pair table."""
        table = self._epoch_end("test")
        if self.global_rank == 0:
            print("\n" + table + "\n", flush=True)

    @override
    def on_validation_epoch_end(self) -> None:
        """Log the mean metrics and the per-pair table."""
        self._epoch_end("val")
