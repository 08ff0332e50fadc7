"""Per-pair scores of a disparity map and their reports: a Markdown table and a strict JSON file.

Used by :class:`~stereo_lightning.tasks.PipelineTask` (``test`` / ``validate``) and by the ``score`` and ``sgbm``
tools, so that every table of the project has the same columns.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from stereo_lightning.files import atomic_write_text
from stereo_lightning.metrics.functional import (
    bad_pixel_rate_per_image,
    d1_error_per_image,
    density_per_image,
    end_point_error_per_image,
    hole_mask,
)

__all__ = ["MASKS", "format_metrics_table", "pair_metrics", "threshold_key", "write_rows_json", "write_text"]

#: Mask names of the scores: ``all`` (every ground-truth pixel) and ``noc`` (non-occluded ones).
MASKS: tuple[str, str] = ("all", "noc")


def threshold_key(threshold: float) -> str:
    """Metric name of a bad-pixel threshold: ``2.0`` -> ``"bad2"``, ``0.5`` -> ``"bad0_5"``."""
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
            out[f"{threshold_key(t)}_{name}"] = 100.0 * float(bad_pixel_rate_per_image(pred, target, mask, t)[0])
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
    cols = [(f"bad-{t:g}", f"{threshold_key(t)}_{mask}", 2) for t in thresholds]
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


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a hidden temporary file in the same folder, then a rename)."""
    atomic_write_text(path, text, durable=False, hidden=True)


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
    write_text(path, json.dumps(_json_value(rows), indent=2))
