"""``stereo-lightning score``: score a folder of predicted disparity maps against a manifest's ground truth.

For the output of ``stereo-lightning predict --output_dir <dir>`` (``<dir>/<scene id>.pfm``) or any folder of
PFMs named by scene id. Prints, per mask (ALL, NOC), the per-pair table of
:func:`~stereo_lightning.reporting.pair_metrics` (bad-N, D1, EPE, density, signed bias) and the mean, and can
write every number to JSON.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.data.validation import validate_dataset
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io import read_pfm
from stereo_lightning.reporting import format_metrics_table, pair_metrics, write_rows_json
from stereo_lightning.signals import check_stop

log = logging.getLogger(__name__)


def score(
    pred_dir: str,
    manifest: str = "../shared/realdata/scenes.json",
    include: str | None = None,
    exclude: str | None = None,
    thresholds: list[float] | None = None,
    offset: float = 0.0,
    json_out: str | None = None,
) -> list[dict[str, float | str]]:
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
    rows: list[dict[str, float | str]] = []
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
        rows.append({"id": sample["id"], **metrics, "beyond_max_disp": share})
    if not rows:
        raise InputError(f"score: no scene of {manifest} with ground truth matched include={include!r}")
    for mask in ("all", "noc"):
        print(format_metrics_table(rows, ts, mask, title=f"\n{mask.upper()} pixels ({len(rows)} pairs, {folder})"))
    if json_out:
        write_rows_json(json_out, rows)
    return rows
