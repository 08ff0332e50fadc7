"""``stereo-lightning score``: score a folder of predicted disparity maps against a manifest's ground truth.

For the output of ``stereo-lightning predict --output_dir <dir>`` (``<dir>/<scene id>.pfm``) or any folder of
PFMs named by scene id. Prints, per mask (ALL, NOC), the per-pair table of
:func:`~stereo_lightning.reporting.pair_metrics` (bad-N, D1, EPE, density, signed bias) and the mean, and can
write every number to JSON.

Where confidence maps lie next to the predictions (``<id>_conf.pfm``, ``predict --write_confidence``), it also
draws the run's density-error curve: the bad-``curve_threshold`` rate of the most confident pixels for every
density (share of the predicted ground-truth pixels kept, 5 % to 100 %), the mean over the pairs that have a
confidence map, as a PNG (``density_error.png`` in the folder unless ``curve_out`` says where); each row gets the
pair's curve and its area (``density_auc``, lower is better).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.data.validation import validate_dataset
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io import read_pfm, write_image
from stereo_lightning.metrics.confidence import default_fractions, sparsification_curve
from stereo_lightning.reporting import format_metrics_table, pair_metrics, write_rows_json
from stereo_lightning.signals import check_stop

log = logging.getLogger(__name__)


def density_error_curve(pred: torch.Tensor, confidence: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                        threshold: float = 2.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The bad-``threshold`` rate of the most confident pixels per density: ``(densities, rates)`` float64.

    Evaluated on the ground-truth pixels that have a prediction; a density ``p`` keeps the ``round(p N)`` most
    confident of those ``N`` pixels (ties as :func:`~stereo_lightning.metrics.confidence.sparsification_curve`).
    """
    shape = target.shape[-2:]
    pred, confidence = pred.reshape(shape), confidence.reshape(shape).double()
    target, valid = target.reshape(shape), valid.reshape(shape).bool()
    predicted = torch.isfinite(pred) & (pred >= 0)
    evaluated = valid & predicted & ~torch.isnan(confidence)
    wrong = (pred.double() - target.double()).abs() > threshold
    conf = torch.where(evaluated, confidence, torch.zeros_like(confidence))
    return sparsification_curve(conf, wrong & evaluated, default_fractions(), evaluated)


def _draw_curve(path: Path, fractions: torch.Tensor, curves: list[list[float]], threshold: float, pairs: int) -> None:
    from stereo_lightning.viz import plot_curve

    mean = np.nanmean(np.asarray(curves, dtype=np.float64), axis=0)
    picture = plot_curve(100.0 * fractions.numpy(), [100.0 * mean], labels=[f"mean of {pairs} pairs"],
                         title=f"density vs bad-{threshold:g} error", x_label="density (% of pixels kept)",
                         y_label=f"bad-{threshold:g} (%)", size=(420, 560), x_range=(0.0, 100.0))
    write_image(path, picture)


def score(
    pred_dir: str,
    manifest: str = "../shared/realdata/scenes.json",
    include: str | None = None,
    exclude: str | None = None,
    thresholds: list[float] | None = None,
    offset: float = 0.0,
    json_out: str | None = None,
    curve_threshold: float = 2.0,
    curve_out: str | None = None,
) -> list[dict[str, Any]]:
    """Score ``<pred_dir>/<scene id>.pfm`` against the ground truth of every scene of ``manifest``.

    Args:
        pred_dir: folder of predicted left disparity maps (PFM, holes as inf / NaN / negative).
        manifest: a ``scenes.json``-format manifest with ground truth.
        include: regex on the scene family (or id); only matching scenes are scored.
        exclude: regex of scenes to leave out.
        thresholds: bad-pixel thresholds (default 1, 2, 3, 4 px).
        offset: subtracted from every prediction before scoring (to measure the effect of a constant sub-pixel
            calibration such as ``StereoPipeline(disparity_offset=...)``); 0 = off.
        json_out: also write the rows to this JSON file.
        curve_threshold: the error threshold (pixels) of the density-error curve.
        curve_out: the PNG of the density-error curve (default ``<pred_dir>/density_error.png``; drawn only when
            some prediction has a ``<id>_conf.pfm``).

    Returns:
        One dict per scored scene: ``id``, the :func:`pair_metrics` keys and ``beyond_max_disp``, the percentage of
        finite predictions above the scene's ``max_disp`` (also logged as a warning when not 0).

    Raises:
        FileNotFoundError: when ``pred_dir`` is missing or a scene has no prediction.
        ValueError: when a prediction's size differs from its ground truth, or it has more than one channel.
    """
    folder = Path(pred_dir)
    if not folder.is_dir():
        raise MissingFileError(f"score: prediction folder {folder} not found")
    ts = [float(t) for t in (thresholds or [1.0, 2.0, 3.0, 4.0])]
    dataset = ManifestDataset(manifest, include=include, exclude=exclude)
    validate_dataset(dataset, ground_truth=True, where=f"score (manifest={manifest})")
    rows: list[dict[str, Any]] = []
    curves: list[list[float]] = []
    fractions = default_fractions()
    for i in range(len(dataset)):
        check_stop(f"after {i} of {len(dataset)} scenes; nothing was written (the table and --json_out "
                   "come at the end); rerun the same command")
        sample = dataset[i]
        if "disp" not in sample:
            continue
        path = folder / f"{sample['id']}.pfm"
        if not path.is_file():
            raise MissingFileError(f"score: no prediction {path} for scene {sample['id']!r} of {manifest}")
        pred = np.ascontiguousarray(read_pfm(path), dtype=np.float32)
        if pred.ndim == 3:
            raise InputError(f"score: {path} is a {pred.shape[2]}-channel PFM; a disparity map has one channel")
        target = sample["disp"]
        if tuple(pred.shape) != tuple(target.shape[-2:]):
            raise InputError(f"score: {path} is {pred.shape[1]}x{pred.shape[0]} but the ground truth of scene "
                             f"{sample['id']!r} is {target.shape[-1]}x{target.shape[-2]}")
        p = torch.from_numpy(pred)
        if offset:
            p = torch.where(torch.isfinite(p) & (p >= 0), (p - offset).clamp_min(0.0), p)
        valid = sample.get("valid", target > 0)
        metrics = pair_metrics(p, target, valid, sample.get("nonocc"), ts)
        # finite values beyond the search range are no disparities (a broken writer, an unscaled map): say so
        finite = torch.isfinite(p) & (p >= 0)
        beyond = finite & (p > float(sample["max_disp"]))
        share = 100.0 * float(beyond.sum()) / max(1, int(finite.sum()))
        if share > 0:
            log.warning("score: %s: %.2f %% of the predicted disparities exceed max_disp=%d (largest %.4g)", path,
                        share, int(sample["max_disp"]), float(p[beyond].max()))
        row: dict[str, Any] = {"id": sample["id"], **metrics, "beyond_max_disp": share}
        conf_path = folder / f"{sample['id']}_conf.pfm"
        if conf_path.is_file():
            conf = np.ascontiguousarray(read_pfm(conf_path), dtype=np.float32)
            if conf.shape != pred.shape:
                raise InputError(f"score: {conf_path} is {conf.shape[1]}x{conf.shape[0]} but {path} is "
                                 f"{pred.shape[1]}x{pred.shape[0]}")
            _, curve = density_error_curve(p, torch.from_numpy(conf), target, valid, curve_threshold)
            row["density_curve"] = [float(v) for v in curve]
            row["density_auc"] = float(fractions[0] * curve[0] + torch.trapezoid(curve, fractions))
            curves.append(row["density_curve"])
        rows.append(row)
    if not rows:
        raise InputError(f"score: no scene of {manifest} with ground truth matched include={include!r}")
    for mask in ("all", "noc"):
        print(format_metrics_table(rows, ts, mask, title=f"\n{mask.upper()} pixels ({len(rows)} pairs, {folder})"))
    if curves:
        target_png = Path(curve_out) if curve_out else folder / "density_error.png"
        _draw_curve(target_png, fractions, curves, curve_threshold, len(curves))
        print(f"\ndensity-error curve of {len(curves)} pairs (bad-{curve_threshold:g}): {target_png}")
    if json_out:
        write_rows_json(json_out, rows)
    return rows
