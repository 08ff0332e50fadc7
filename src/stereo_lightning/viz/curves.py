"""Line plots (curves with axes, ticks and a legend), drawn with OpenCV.

Part of :mod:`stereo_lightning.viz` (which re-exports every name).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
from torch import Tensor

from stereo_lightning.viz.annotate import _axis, _fmt
from stereo_lightning.viz.maps import ArrayLike, _to_numpy

__all__ = ["plot_curve"]

# Distinct line colours (RGB) for plot_curve.
_PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
)


def _curves(xs: ArrayLike | Sequence[ArrayLike], ys: ArrayLike | Sequence[ArrayLike]) -> list[tuple[np.ndarray, ...]]:
    """Normalise ``(xs, ys)`` to a list of ``(x, y)`` 1-D float arrays of equal length."""
    fn = "plot_curve"

    def split(v: ArrayLike | Sequence[ArrayLike], name: str) -> list[np.ndarray]:
        if isinstance(v, (np.ndarray, Tensor)):
            a = _to_numpy(v, name, fn).astype(np.float64)
            if a.ndim == 1:
                return [a]
            if a.ndim == 2:
                return list(a)
            raise ValueError(f"{fn}: `{name}` must be 1-D, 2-D (one row per curve) or a list, got shape {a.shape}")
        items = list(v)
        if items and all(np.isscalar(i) for i in items):
            return [np.asarray(items, dtype=np.float64)]
        return [np.asarray(_to_numpy(i, name, fn) if isinstance(i, Tensor) else i, dtype=np.float64).reshape(-1)
                for i in items]

    y_list = split(ys, "ys")
    x_list = split(xs, "xs")
    if not y_list:
        raise ValueError(f"{fn}: `ys` holds no curve")
    if len(x_list) == 1 and len(y_list) > 1:
        x_list = x_list * len(y_list)
    if len(x_list) != len(y_list):
        raise ValueError(f"{fn}: got {len(x_list)} x arrays for {len(y_list)} curves")
    for i, (x, y) in enumerate(zip(x_list, y_list, strict=True)):
        if x.shape != y.shape:
            raise ValueError(f"{fn}: curve {i} has {x.size} x values and {y.size} y values")
    return list(zip(x_list, y_list, strict=True))


def plot_curve(
    xs: ArrayLike | Sequence[ArrayLike],
    ys: ArrayLike | Sequence[ArrayLike],
    labels: Sequence[str] | None = None,
    title: str = "",
    x_label: str = "",
    y_label: str = "",
    size: tuple[int, int] = (360, 480),
    x_range: tuple[float, float] | None = None,
    y_range: tuple[float, float] | None = None,
    num_ticks: int = 5,
    legend_loc: Literal["upper left", "upper right", "lower left", "lower right"] = "upper left",
) -> np.ndarray:
    """Line plot drawn with OpenCV: axes with ticks, one polyline per curve, optional legend.

    Non-finite points break a line instead of being drawn. Useful for sparsification curves and training curves.

    Args:
        xs: x values: one 1-D array shared by all curves, or one array per curve.
        ys: y values: a 1-D array (one curve), a 2-D array (one row per curve) or a list of 1-D arrays.
        labels: optional legend entries, one per curve.
        title: text above the plot.
        x_label: text under the x axis.
        y_label: text left of the y axis (written vertically).
        size: ``(height, width)`` of the picture in pixels.
        x_range: ``(min, max)`` of the x axis; default the finite data range.
        y_range: ``(min, max)`` of the y axis; default the finite data range.
        num_ticks: approximate number of ticks per axis (at least 2); ticks are round numbers and the data range is
            widened to the enclosing ticks unless ``x_range``/``y_range`` is given.
        legend_loc: corner of the legend (upper left suits rising sparsification curves).

    Returns:
        ``(H,W,3)`` uint8 RGB on a white background.
    """
    fn = "plot_curve"
    curves = _curves(xs, ys)
    if labels is not None and len(labels) != len(curves):
        raise ValueError(f"{fn}: got {len(labels)} labels for {len(curves)} curves")
    height, width = size
    if height < 100 or width < 150:
        raise ValueError(f"{fn}: `size` must be at least (100, 150), got {size}")
    if num_ticks < 2:
        raise ValueError(f"{fn}: `num_ticks` must be >= 2, got {num_ticks}")
    if legend_loc not in ("upper left", "upper right", "lower left", "lower right"):
        raise ValueError(f"{fn}: unknown `legend_loc` {legend_loc!r}")

    def axis(index: int, given: tuple[float, float] | None) -> tuple[float, float, np.ndarray]:
        if given is not None:
            lo, hi = float(given[0]), float(given[1])
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise ValueError(f"{fn}: an axis range must be finite with max > min, got {given}")
            return _axis(lo, hi, num_ticks, expand=False)
        values = np.concatenate([c[index][np.isfinite(c[0]) & np.isfinite(c[1])] for c in curves])
        if not values.size:
            return _axis(0.0, 1.0, num_ticks, expand=False)
        return _axis(float(values.min()), float(values.max()), num_ticks, expand=True)

    x_lo, x_hi, x_ticks = axis(0, x_range)
    y_lo, y_hi, y_ticks = axis(1, y_range)

    font, scale, ink = cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0)
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    left, right = 62 if y_label else 48, 12
    top, bottom = 26 if title else 12, 40 if x_label else 26
    x0, x1, y0, y1 = left, width - right, top, height - bottom  # plot box, y0 at the top

    def to_px(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        px = x0 + (x - x_lo) / (x_hi - x_lo) * (x1 - x0)
        py = y1 - (y - y_lo) / (y_hi - y_lo) * (y1 - y0)
        return px, py

    grid_px, _ = to_px(x_ticks, np.full_like(x_ticks, y_lo))
    for value, px in zip(x_ticks, grid_px, strict=True):
        tx = int(np.rint(px))  # a Python int for OpenCV, whatever the NumPy version
        cv2.line(img, (tx, y0), (tx, y1), (232, 232, 232), 1)
        label = _fmt(value)
        (tw, th), _ = cv2.getTextSize(label, font, scale, 1)
        cv2.putText(img, label, (tx - tw // 2, y1 + th + 6), font, scale, ink, 1, cv2.LINE_AA)
    _, grid_py = to_px(np.full_like(y_ticks, x_lo), y_ticks)
    for value, py in zip(y_ticks, grid_py, strict=True):
        ty = int(np.rint(py))
        cv2.line(img, (x0, ty), (x1, ty), (232, 232, 232), 1)
        label = _fmt(value)
        (tw, th), _ = cv2.getTextSize(label, font, scale, 1)
        cv2.putText(img, label, (x0 - tw - 4, ty + th // 2), font, scale, ink, 1, cv2.LINE_AA)
    cv2.rectangle(img, (x0, y0), (x1, y1), ink, 1)

    plot_area = img[y0 : y1 + 1, x0 : x1 + 1]  # a view: lines are clipped to the box
    for k, (x, y) in enumerate(curves):
        colour = _PALETTE[k % len(_PALETTE)]
        px, py = to_px(x, y)
        finite = np.isfinite(px) & np.isfinite(py)
        # Split at non-finite points; each run of finite points is one polyline.
        breaks = np.flatnonzero(np.diff(finite.astype(np.int8)) != 0) + 1
        for seg_idx in np.split(np.arange(x.size), breaks):
            if seg_idx.size == 0 or not finite[seg_idx[0]]:
                continue
            pts = np.stack([px[seg_idx] - x0, py[seg_idx] - y0], axis=1)
            pts = np.clip(pts, -1e4, 1e4).round().astype(np.int32).reshape(-1, 1, 2)
            if pts.shape[0] == 1:
                cv2.circle(plot_area, tuple(int(v) for v in pts[0, 0]), 2, colour, -1, cv2.LINE_AA)
            else:
                cv2.polylines(plot_area, [pts], False, colour, 2, cv2.LINE_AA)

    if title:
        (tw, th), _ = cv2.getTextSize(title, font, 0.5, 1)
        cv2.putText(img, title, ((width - tw) // 2, top - 8), font, 0.5, ink, 1, cv2.LINE_AA)
    if x_label:
        (tw, th), _ = cv2.getTextSize(x_label, font, scale, 1)
        cv2.putText(img, x_label, ((x0 + x1 - tw) // 2, height - 6), font, scale, ink, 1, cv2.LINE_AA)
    if y_label:
        (tw, th), base = cv2.getTextSize(y_label, font, scale, 1)
        strip = np.full((th + base + 2, tw + 2, 3), 255, dtype=np.uint8)
        cv2.putText(strip, y_label, (1, th + 1), font, scale, ink, 1, cv2.LINE_AA)
        strip = np.rot90(strip)  # reads bottom to top
        sh, sw = strip.shape[:2]
        ys0 = max(0, (y0 + y1 - sh) // 2)
        sh = min(sh, height - ys0)
        img[ys0 : ys0 + sh, 2 : 2 + sw] = strip[:sh]
    if labels:
        (_, th), _ = cv2.getTextSize("Ag", font, scale, 1)
        box_w = max(cv2.getTextSize(s, font, scale, 1)[0][0] for s in labels) + 34
        box_h = len(labels) * (th + 8) + 6
        bx0 = x0 + 6 if legend_loc.endswith("left") else max(x0 + 2, x1 - box_w - 6)
        by0 = y0 + 6 if legend_loc.startswith("upper") else max(y0 + 2, y1 - box_h - 6)
        cv2.rectangle(img, (bx0, by0), (bx0 + box_w, by0 + box_h), (255, 255, 255), -1)
        cv2.rectangle(img, (bx0, by0), (bx0 + box_w, by0 + box_h), (160, 160, 160), 1)
        for k, text in enumerate(labels):
            yy = by0 + 6 + k * (th + 8) + th
            colour = _PALETTE[k % len(_PALETTE)]
            cv2.line(img, (bx0 + 6, yy - th // 2), (bx0 + 26, yy - th // 2), colour, 2, cv2.LINE_AA)
            cv2.putText(img, text, (bx0 + 30, yy), font, scale, ink, 1, cv2.LINE_AA)
    return img
