"""Test and predict with a matching-cost network followed by the classical post-processing (:class:`StereoPipeline`).

:class:`PipelineTask` has no training step. Its network is injected (``class_path``), optionally with the weights of
a :class:`~stereo_lightning.tasks.MatchingCostTask` checkpoint, or comes from the pretrained CNES MC-CNN weights.
``predict`` returns one disparity map per pair at the size of the images on disk; ``test`` / ``validate`` score
every pair on the ALL (every ground-truth pixel) and NOC (non-occluded) masks, log the means and a per-pair table,
and print the table at the end of ``test``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from lightning.pytorch import LightningModule
from lightning.pytorch.loggers import TensorBoardLogger
from torch import Tensor, nn

from stereo_lightning.metrics import BadPixelRate, D1Error, Density, EndPointError
from stereo_lightning.metrics.functional import (
    bad_pixel_rate_per_image,
    d1_error_per_image,
    density_per_image,
    end_point_error_per_image,
    hole_mask,
)
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.pipeline import PresetVariant, StereoPipeline

__all__ = ["PipelineTask", "format_metrics_table", "pair_metrics", "restore_original_size"]

log = logging.getLogger(__name__)

PretrainedName = Literal["mccnn_fast_mb", "mccnn_acrt_mb"]
_PRETRAINED_VARIANT = {"mccnn_fast_mb": "fast", "mccnn_acrt_mb": "accurate"}
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
MASKS = ("all", "noc")


# ------------------------------------------------------------------------------------------------------ scoring
def _key(threshold: float) -> str:
    return f"bad{threshold:g}".replace(".", "_")


def pair_metrics(
    pred: Tensor,
    target: Tensor,
    valid: Tensor,
    nonocc: Tensor | None = None,
    thresholds: Sequence[float] = (1.0, 2.0, 3.0, 4.0),
) -> dict[str, float]:
    """Scores of one prediction on the ALL and NOC masks (rates in percent).

    For each mask: ``bad<t>`` (``|pred - gt| > t`` or hole, percent), ``d1`` (KITTI 2015 D1, percent), ``epe``
    (pixels, non-hole pixels), ``density`` (percent of mask pixels with a prediction), ``bias`` (mean signed error
    ``pred - gt`` over non-hole pixels) and ``bias_1px`` (the same over the pixels with ``|pred - gt| < 1``, the
    sub-pixel bias without the outliers). Keys are ``<metric>_<mask>``.

    Args:
        pred: ``(1, H, W)`` or ``(1, 1, H, W)`` disparity (holes: NaN, inf or negative).
        target: ground truth of the same size (0 = none).
        valid: ``(1, H, W)`` bool ALL mask.
        nonocc: ``(1, H, W)`` bool NOC mask (default: ``valid``).
        thresholds: bad-pixel thresholds in pixels.

    Returns:
        A flat dict of floats (``NaN`` where a mask is empty).
    """
    pred = pred.reshape(1, *pred.shape[-2:]).float()
    target = target.reshape(1, *target.shape[-2:]).float().to(pred.device)
    masks = {"all": valid.reshape(1, *valid.shape[-2:]).to(pred.device)}
    masks["noc"] = masks["all"] if nonocc is None else nonocc.reshape(masks["all"].shape).to(pred.device)
    out: dict[str, float] = {}
    holes = hole_mask(pred)
    for name, mask in masks.items():
        for t in thresholds:
            out[f"{_key(t)}_{name}"] = 100.0 * float(bad_pixel_rate_per_image(pred, target, mask, t)[0])
        out[f"d1_{name}"] = 100.0 * float(d1_error_per_image(pred, target, mask)[0])
        out[f"epe_{name}"] = float(end_point_error_per_image(pred, target, mask)[0])
        out[f"density_{name}"] = 100.0 * float(density_per_image(pred, mask)[0])
        counted = mask & ~holes & torch.isfinite(target)
        err = (pred - target)[counted].double()
        out[f"bias_{name}"] = float(err.mean()) if err.numel() else math.nan
        near = err[err.abs() < 1]
        out[f"bias_1px_{name}"] = float(near.mean()) if near.numel() else math.nan
    return out


def format_metrics_table(rows: Sequence[dict[str, Any]], thresholds: Sequence[float] = (1.0, 2.0, 3.0, 4.0),
                         mask: Literal["all", "noc"] = "all", title: str | None = None) -> str:
    """Markdown table of :func:`pair_metrics` rows (one per pair, plus the mean over pairs).

    Args:
        rows: dicts with ``id``, optional ``seconds`` and the keys of :func:`pair_metrics`.
        thresholds: the bad-pixel thresholds of the rows.
        mask: which mask's columns to show.
        title: optional first line.

    Returns:
        The table text.
    """
    cols = [(f"bad-{t:g}", f"{_key(t)}_{mask}", 2) for t in thresholds]
    cols += [("D1", f"d1_{mask}", 2), ("EPE", f"epe_{mask}", 3), ("density", f"density_{mask}", 1),
             ("bias", f"bias_{mask}", 3), ("bias<1px", f"bias_1px_{mask}", 3)]
    with_time = any("seconds" in r for r in rows)
    head = ["pair", *[c[0] for c in cols]] + (["time s"] if with_time else [])
    lines = [title] if title else []
    lines += ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]

    def fmt(value: Any, digits: int) -> str:
        return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"

    for r in rows:
        cells = [str(r["id"]), *[fmt(r.get(k), d) for _, k, d in cols]]
        if with_time:
            cells.append(fmt(r.get("seconds"), 1))
        lines.append("| " + " | ".join(cells) + " |")
    if rows:
        means = []
        for _, k, d in cols:
            values = [r[k] for r in rows if k in r and not math.isnan(r[k])]
            means.append(f"**{fmt(sum(values) / len(values), d)}**" if values else "n/a")
        cells = ["**mean**", *means]
        if with_time:
            times = [r["seconds"] for r in rows if "seconds" in r]
            cells.append(f"**{fmt(sum(times) / max(len(times), 1), 1)}**")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def restore_original_size(disp: Tensor, orig_size: tuple[int, int], crop_top: int = 0, downscale: int = 1,
                          fill: float = float("nan")) -> Tensor:
    """Undo :class:`~stereo_lightning.data.pairs.StereoPairDataModule`'s downscaling and bottom crop.

    A half-resolution map is upsampled ×2 with nearest neighbours and its disparities doubled (as the MiddEval3 SDK
    does); a bottom-cropped map is pasted into the bottom rows of a map of the original size filled with ``fill``.

    Args:
        disp: ``(B, 1, h, w)`` map (disparities or confidences).
        orig_size: ``(H, W)`` on disk.
        crop_top: rows removed at the top.
        downscale: 1 or 2.
        fill: value of the rows that were cropped away (NaN: no prediction).

    Returns:
        ``(B, 1, H, W)``.
    """
    height, width = orig_size
    out = disp
    if downscale != 1:
        out = F.interpolate(out.float(), size=(height - crop_top, width), mode="nearest") * downscale
    if crop_top > 0:
        full = out.new_full((out.shape[0], 1, height, width), fill)
        full[..., crop_top:, :] = out
        out = full
    return out


def _atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ------------------------------------------------------------------------------------------------------ the task
class PipelineTask(LightningModule):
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
        pipeline: a :class:`StereoPipeline`, or a preset name (``middlebury_accurate``, ``kitti2015_fast``, ...).
        variant: preset variant, ``"ours"`` (left-right check everywhere) or ``"parity"`` (reference behaviour).
        pipeline_options: constructor arguments overriding the preset's (e.g. ``{"bilateral": false}``).
        dtype: compute dtype of the network (``bfloat16`` is 2-3x faster on CPUs with AVX-512-BF16).
        chunk: disparities per decision-network step (accurate networks; bounds their memory).
        memory_budget_gb: memory a pair may use, in GiB; ``"auto"`` = free memory of the device; ``None`` = no check.
            A pair over budget fails before its volumes are allocated.
        thresholds: bad-pixel thresholds of the test metrics.
        full_resolution: when the batch holds full-resolution ground truth (``StereoPairDataModule(downscale=2)``),
            score the ×2-upsampled prediction against it (Middlebury protocol); else score at run resolution.
        num_logged_images: pairs whose disparity and error images go to TensorBoard.
        error_threshold: threshold of the logged error images.
        stage_progress: show the running stage on the progress bar (or log a line per stage without one).
        results_file: write the per-pair rows there (``.json``; a ``.md`` table is written next to it).
    """

    def __init__(
        self,
        network: MatchingNetwork | None = None,
        checkpoint: str | None = None,
        pretrained: PretrainedName | None = None,
        pretrained_path: str | None = None,
        pipeline: StereoPipeline | str = "middlebury_accurate",
        variant: PresetVariant = "ours",
        pipeline_options: dict[str, Any] | None = None,
        dtype: Literal["float32", "bfloat16", "float16"] | None = None,
        chunk: int | None = None,
        memory_budget_gb: float | Literal["auto"] | None = "auto",
        thresholds: list[float] | None = None,
        full_resolution: bool = True,
        num_logged_images: int = 4,
        error_threshold: float = 2.0,
        stage_progress: bool = True,
        results_file: str | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["network", "pipeline"])
        self.network: MatchingNetwork = self._build_network(network, checkpoint, pretrained, pretrained_path)
        if isinstance(pipeline, str):
            self.pipeline = StereoPipeline.preset(pipeline, variant, **(pipeline_options or {}))
        elif isinstance(pipeline, StereoPipeline):
            if pipeline_options:
                raise ValueError("PipelineTask: pipeline_options apply to a preset name, not to an injected pipeline")
            self.pipeline = pipeline
        else:
            raise TypeError(f"PipelineTask: pipeline must be a StereoPipeline or a preset name, got "
                            f"{type(pipeline).__name__}")
        if dtype is not None and dtype not in _DTYPES:
            raise ValueError(f"PipelineTask: dtype must be one of {sorted(_DTYPES)} or None, got {dtype!r}")
        self.compute_dtype = _DTYPES[dtype] if dtype is not None else None
        self.chunk = chunk
        if memory_budget_gb is not None and memory_budget_gb != "auto" and not float(memory_budget_gb) > 0:
            raise ValueError(
                f"PipelineTask: memory_budget_gb must be positive, 'auto' or None, got {memory_budget_gb!r}"
            )
        self.memory_budget_gb = memory_budget_gb
        self.thresholds = [float(t) for t in (thresholds if thresholds is not None else (1.0, 2.0, 3.0, 4.0))]
        self.full_resolution = bool(full_resolution)
        self.num_logged_images = int(num_logged_images)
        self.error_threshold = float(error_threshold)
        self.stage_progress = bool(stage_progress)
        self.results_file = results_file
        #: Set by :class:`~stereo_lightning.callbacks.DisparityWriter` to receive the left post-SGM volume.
        self.return_cost_volume = False
        metrics: dict[str, nn.Module] = {}
        for mask in MASKS:
            for t in self.thresholds:
                metrics[f"{_key(t)}_{mask}"] = BadPixelRate(threshold=t)
            metrics[f"d1_{mask}"] = D1Error()
            metrics[f"epe_{mask}"] = EndPointError()
            metrics[f"density_{mask}"] = Density()
        self.metrics = nn.ModuleDict(metrics)
        #: Per-pair rows of the current test / validation epoch.
        self.pair_rows: list[dict[str, Any]] = []

    # -------------------------------------------------------------------------------------------- network
    @staticmethod
    def _build_network(network: MatchingNetwork | None, checkpoint: str | None, pretrained: str | None,
                       pretrained_path: str | None) -> MatchingNetwork:
        if network is not None and not isinstance(network, MatchingNetwork):
            raise TypeError(f"PipelineTask: network must be a MatchingNetwork, got {type(network).__name__}")
        if pretrained is not None and checkpoint is not None:
            raise ValueError("PipelineTask: give pretrained or checkpoint, not both")
        if pretrained_path is not None and pretrained is None:
            raise ValueError("PipelineTask: pretrained_path needs pretrained='mccnn_fast_mb' or 'mccnn_acrt_mb'")
        if pretrained is not None:
            if pretrained not in _PRETRAINED_VARIANT:
                raise ValueError(f"PipelineTask: pretrained must be one of {sorted(_PRETRAINED_VARIANT)}, got "
                                 f"{pretrained!r}")
            from stereo_lightning.models.pretrained import load_mccnn_pretrained

            variant = _PRETRAINED_VARIANT[pretrained]
            loaded = load_mccnn_pretrained(variant, path=pretrained_path)  # type: ignore[arg-type]
            if network is None:
                return loaded
            _load_weights(network, loaded.state_dict(), f"pretrained weights {pretrained!r}")
            return network
        if checkpoint is not None:
            return _network_from_checkpoint(network, checkpoint)
        if network is None:
            raise ValueError("PipelineTask: no network; pass network (class_path), checkpoint or pretrained")
        return network

    # -------------------------------------------------------------------------------------------- running
    def _budget(self) -> int | Literal["auto"] | None:
        if self.memory_budget_gb is None or self.memory_budget_gb == "auto":
            return self.memory_budget_gb  # type: ignore[return-value]
        return int(float(self.memory_budget_gb) * 2**30)

    def _stage_callback(self, pair_id: str) -> Any:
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
                bar.set_postfix_str(f"{pair_id}: {stage}" + ("" if seconds is None else f" {seconds:.1f}s"),
                                    refresh=True)
            elif seconds is not None:
                log.info("%s: %s %.2f s", pair_id, stage, seconds)

        return callback

    def run_pair(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Run the network and the pipeline on one batch (one pair); returns :meth:`StereoPipeline.run_network`'s."""
        left, right = batch["left"], batch["right"]
        if left.shape[0] != 1:
            raise ValueError(f"PipelineTask: batches hold one pair (images differ in size), got {left.shape[0]}")
        max_disp = int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
        pair_id = _pair_id(batch)
        return self.pipeline.run_network(self.network, left, right, max_disp, chunk=self.chunk,
                                         dtype=self.compute_dtype, memory_budget=self._budget(),
                                         stage_callback=self._stage_callback(pair_id))

    @staticmethod
    def _geometry(batch: dict[str, Any], disp: Tensor) -> tuple[tuple[int, int], int, int]:
        if "orig_size" in batch:
            size = torch.as_tensor(batch["orig_size"]).reshape(-1, 2)[0]
            orig = (int(size[0]), int(size[1]))
        else:
            orig = (int(disp.shape[-2]), int(disp.shape[-1]))
        crop_top = int(torch.as_tensor(batch.get("crop_top", 0)).reshape(-1)[0])
        downscale = int(torch.as_tensor(batch.get("downscale", 1)).reshape(-1)[0])
        return orig, crop_top, downscale

    def forward(self, left: Tensor, right: Tensor, max_disp: int) -> Tensor:
        """``(1, 1, H, W)`` disparity of images in ``[0, 1]`` (no resizing)."""
        return self.run_pair({"left": left, "right": right, "max_disp": max_disp, "id": ["pair"]})["disp"]

    def predict_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        """Disparity (and confidence) of one pair at the size of its images on disk.

        Returns:
            ``id``, ``disp`` ``(1, H, W)`` float32 on CPU (NaN where nothing was predicted, e.g. cropped rows),
            ``confidence`` (same shape) or ``None``, ``max_disp``, ``seconds``, ``timings`` and, when
            :attr:`return_cost_volume` is set, ``cost_volume``: the left post-SGM volume ``(D, h, w)`` float16 at
            run resolution.
        """
        out = self.run_pair(batch)
        orig, crop_top, downscale = self._geometry(batch, out["disp"])
        disp = restore_original_size(out["disp"], orig, crop_top, downscale)
        conf = out["confidence"]
        if conf is not None:
            conf = F.interpolate(conf.float(), size=(orig[0] - crop_top, orig[1]), mode="nearest")
            conf = restore_original_size(conf, orig, crop_top, 1)
        result: dict[str, Any] = {
            "id": _pair_id(batch),
            "disp": disp[0].float().cpu(),
            "confidence": None if conf is None else conf[0].float().cpu(),
            "max_disp": int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0]) * downscale,
            "seconds": float(out["timings"]["total"]),
            "timings": dict(out["timings"]),
        }
        if self.return_cost_volume:
            result["cost_volume"] = out["cost_left"][0].to(torch.float16).cpu()
        return result

    # -------------------------------------------------------------------------------------------- scoring
    def _score(self, batch: dict[str, Any], stage: str) -> None:
        if "disp" not in batch:
            raise ValueError(f"PipelineTask.{stage}: pair {_pair_id(batch)!r} has no ground truth; use predict, or "
                             "a data source with ground truth")
        out = self.run_pair(batch)
        disp = out["disp"]
        target, valid, nonocc = batch["disp"], batch["valid"], batch["nonocc"]
        downscale = int(torch.as_tensor(batch.get("downscale", 1)).reshape(-1)[0])
        if self.full_resolution and "full_disp" in batch:
            target, valid, nonocc = batch["full_disp"], batch["full_valid"], batch["full_nonocc"]
            disp = F.interpolate(disp, size=tuple(target.shape[-2:]), mode="nearest") * downscale
        for mask_name, mask in (("all", valid), ("noc", nonocc)):
            for key, metric in self.metrics.items():
                if not key.endswith(f"_{mask_name}"):
                    continue
                if key.startswith("density"):
                    metric.update(disp, mask)
                else:
                    metric.update(disp, target, mask)
        row: dict[str, Any] = {"id": _pair_id(batch), "height": int(disp.shape[-2]), "width": int(disp.shape[-1]),
                               "max_disp": int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0]),
                               "seconds": float(out["timings"]["total"])}
        row.update(pair_metrics(disp, target, valid, nonocc, self.thresholds))
        row["timings"] = {k: round(v, 4) for k, v in out["timings"].items()}
        self.pair_rows.append(row)
        if len(self.pair_rows) <= self.num_logged_images:
            self._log_images(stage, row["id"], disp, target, valid, int(row["max_disp"]) * downscale)

    def _log_images(self, stage: str, pair_id: str, disp: Tensor, target: Tensor, valid: Tensor,
                    max_disp: int) -> None:
        loggers = [lg for lg in (self.loggers or []) if isinstance(lg, TensorBoardLogger)]
        if not loggers or self.global_rank != 0:
            return
        from stereo_lightning.viz import colorize_disparity, error_map, make_stereo_grid, to_chw_float

        d = disp[0, 0].float().cpu().numpy()
        t = target.reshape(target.shape[-2:]).float().cpu().numpy()
        v = valid.reshape(valid.shape[-2:]).cpu().numpy()
        grid = make_stereo_grid([[colorize_disparity(d, max_disp=float(max_disp)),
                                  colorize_disparity(t, max_disp=float(max_disp), valid=v),
                                  error_map(d, t, v, threshold=self.error_threshold)]])
        for lg in loggers:
            lg.experiment.add_image(f"images/{stage}/{pair_id}", to_chw_float(grid), self.global_step)

    def test_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> None:
        """Score one pair (ALL and NOC masks)."""
        self._score(batch, "test")

    def validation_step(self, batch: dict[str, Any], batch_idx: int, dataloader_idx: int = 0) -> None:
        """Score one pair (ALL and NOC masks)."""
        self._score(batch, "val")

    def on_test_epoch_start(self) -> None:
        """Start a new table."""
        self.pair_rows = []

    def on_validation_epoch_start(self) -> None:
        """Start a new table."""
        self.pair_rows = []

    def _epoch_end(self, stage: str) -> str:
        for key, metric in self.metrics.items():
            value = metric.compute()
            scale = 1.0 if key.startswith("epe") else 100.0
            self.log(f"{stage}/{key}", scale * value, sync_dist=True)
            metric.reset()
        table = "\n\n".join(format_metrics_table(self.pair_rows, self.thresholds, mask,
                                                 title=f"**{stage}: {mask.upper()} pixels** (rates in %)")
                            for mask in MASKS)
        for lg in self.loggers or []:
            if isinstance(lg, TensorBoardLogger) and self.global_rank == 0:
                lg.experiment.add_text(f"{stage}/pairs", table, self.global_step)
        if self.results_file is not None and self.global_rank == 0:
            path = Path(self.results_file)
            write_rows_json(path, self.pair_rows)
            _atomic_text(path.with_suffix(".md"), table + "\n")
        return table

    def on_test_epoch_end(self) -> None:
        """Log the mean metrics and print the per-pair table."""
        table = self._epoch_end("test")
        if self.global_rank == 0:
            print("\n" + table + "\n", flush=True)

    def on_validation_epoch_end(self) -> None:
        """Log the mean metrics and the per-pair table."""
        self._epoch_end("val")

    def configure_optimizers(self) -> None:
        """No training: the task only tests and predicts."""
        return


def _json_value(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None  # empty masks give NaN: JSON has no NaN, null is what readers expect
    return value


def write_rows_json(path: str | Path, rows: Any) -> None:
    """Write metric rows as JSON, atomically, with NaN as ``null`` and numpy scalars as numbers."""
    _atomic_text(Path(path), json.dumps(_json_value(rows), indent=2))


def _pair_id(batch: dict[str, Any]) -> str:
    ids = batch.get("id", "pair")
    return str(ids[0]) if isinstance(ids, (list, tuple)) else str(ids)


def _load_weights(network: nn.Module, state: dict[str, Tensor], what: str) -> None:
    target = network.state_dict()
    missing = sorted(set(target) - set(state))
    extra = sorted(set(state) - set(target))
    wrong = [k for k in target if k in state and tuple(state[k].shape) != tuple(target[k].shape)]
    if missing or extra or wrong:
        raise ValueError(
            f"PipelineTask: {what} do not fit {type(network).__name__}: missing {missing[:8]}, unexpected "
            f"{extra[:8]}, wrong shape {wrong[:8]}"
        )
    network.load_state_dict(state, strict=True)


def _network_from_checkpoint(network: MatchingNetwork | None, checkpoint: str) -> MatchingNetwork:
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"PipelineTask: checkpoint {path} not found")
    if network is None:
        from stereo_lightning.tasks.matching_cost import MatchingCostTask

        try:
            task = MatchingCostTask.load_from_checkpoint(path, map_location="cpu")
        except TypeError as err:
            raise ValueError(
                f"PipelineTask: {path} does not record its network's configuration ({err}); inject the "
                "architecture with --model.network and keep --model.checkpoint for the weights"
            ) from err
        return task.network
    try:
        # A Lightning checkpoint is a trusted local file here, as for ``load_from_checkpoint``.
        content = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises pickle, zip and runtime errors for foreign files
        raise ValueError(f"PipelineTask: {path} is not a readable checkpoint ({type(err).__name__}: {err})") from err
    state = content.get("state_dict") if isinstance(content, dict) else None
    if not isinstance(state, dict):
        raise ValueError(f"PipelineTask: {path} has no 'state_dict' (not a Lightning checkpoint)")
    weights = {k[len("network."):]: v for k, v in state.items() if k.startswith("network.")}
    if not weights:
        raise ValueError(f"PipelineTask: {path} holds no 'network.*' weights (not a MatchingCostTask checkpoint)")
    _load_weights(network, weights, f"the weights of {path}")
    return network
