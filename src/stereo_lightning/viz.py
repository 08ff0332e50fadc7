"""Pictures of disparities, errors and curves: pure functions returning ``(H, W, 3)`` uint8 RGB arrays.

Inputs are NumPy arrays or torch tensors (any device; they are copied to the host). A disparity map may be ``(H, W)``,
``(1, H, W)`` or ``(H, W, 1)``. Everything is drawn with OpenCV, so there is no plotting dependency;
:func:`to_chw_float` converts a picture for ``SummaryWriter.add_image``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
import torch
from torch import Tensor

from stereo_lightning.checks import check_positive, check_same_shape
from stereo_lightning.errors import InputError

ArrayLike = np.ndarray | Tensor

__all__ = [
    "KITTI_ERROR_COLORS",
    "colorize_disparity",
    "error_map",
    "make_stereo_grid",
    "plot_curve",
    "to_chw_float",
]

#: Log-scale error colours of the KITTI stereo devkit: ``(low, high, R, G, B)`` with the error normalised so that 1 is
#: the outlier threshold; blue shades are inliers, orange to red outliers.
KITTI_ERROR_COLORS: tuple[tuple[float, float, int, int, int], ...] = (
    (0.0, 0.0625, 49, 54, 149),
    (0.0625, 0.125, 69, 117, 180),
    (0.125, 0.25, 116, 173, 209),
    (0.25, 0.5, 171, 217, 233),
    (0.5, 1.0, 224, 243, 248),
    (1.0, 2.0, 254, 224, 144),
    (2.0, 4.0, 253, 174, 97),
    (4.0, 8.0, 244, 109, 67),
    (8.0, 16.0, 215, 48, 39),
    (16.0, float("inf"), 165, 0, 38),
)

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


# ---------------------------------------------------------------------------------------------------------------------
# Conversions
# ---------------------------------------------------------------------------------------------------------------------
def _to_numpy(x: ArrayLike, name: str, fn: str) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().to("cpu").numpy()
    if isinstance(x, np.ndarray):
        return x
    raise TypeError(f"{fn}: `{name}` must be a numpy array or a torch tensor, got {type(x).__name__}")


def _as_map(x: ArrayLike, name: str, fn: str) -> np.ndarray:
    """Return a 2-D float64 map from ``(H,W)``, ``(1,H,W)`` or ``(H,W,1)``."""
    a = _to_numpy(x, name, fn)
    if a.ndim == 3 and a.shape[0] == 1:
        a = a[0]
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"{fn}: `{name}` must be (H,W), (1,H,W) or (H,W,1), got shape {a.shape}")
    return a.astype(np.float64, copy=False)


def _as_mask(valid: ArrayLike | None, shape: tuple[int, ...], fn: str) -> np.ndarray | None:
    if valid is None:
        return None
    v = _to_numpy(valid, "valid", fn)
    if v.ndim == 3 and v.shape[0] == 1:
        v = v[0]
    elif v.ndim == 3 and v.shape[2] == 1:
        v = v[..., 0]
    if v.shape != shape:
        raise ValueError(f"{fn}: `valid` has shape {v.shape}, expected {shape}")
    if v.dtype != np.bool_:
        raise TypeError(f"{fn}: `valid` must be a bool mask, got dtype {v.dtype}")
    return v


def _to_rgb_u8(img: ArrayLike, name: str, fn: str) -> np.ndarray:
    """``(H,W)``, ``(H,W,1|3)`` array (or ``(C,H,W)`` tensor) in uint8 or float ``[0, 1]`` -> ``(H,W,3)`` uint8."""
    if isinstance(img, Tensor):
        t = img.detach().to("cpu")
        if t.dim() == 3 and t.shape[0] in (1, 3):
            t = t.permute(1, 2, 0)
        a = t.numpy()
    else:
        a = _to_numpy(img, name, fn)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 3) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{fn}: `{name}` must be an (H,W), (H,W,1) or (H,W,3) image, got shape {a.shape}")
    if a.dtype == np.bool_:
        a = a.astype(np.uint8) * 255
    elif a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating):
            raise TypeError(f"{fn}: `{name}` must be uint8, bool or float in [0, 1], got dtype {a.dtype}")
        a = (np.clip(np.nan_to_num(a, nan=0.0), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return np.ascontiguousarray(a)


def _colormap_id(name: str) -> int:
    attr = f"COLORMAP_{name.upper()}"
    if not hasattr(cv2, attr):
        known = sorted(k[len("COLORMAP_"):].lower() for k in dir(cv2) if k.startswith("COLORMAP_"))
        raise InputError(f"colorize_disparity: unknown `colormap` {name!r}; choose 'gray' or one of {known}")
    return int(getattr(cv2, attr))


def to_chw_float(img: ArrayLike) -> Tensor:
    """``(H,W,3)`` uint8 picture -> ``(3,H,W)`` float32 tensor in ``[0, 1]`` (the default ``add_image`` layout).

    Args:
        img: an image accepted by :func:`make_stereo_grid` (gray images are repeated to 3 channels).

    Returns:
        A contiguous CPU tensor.
    """
    rgb = _to_rgb_u8(img, "img", "to_chw_float")
    return torch.from_numpy(rgb).permute(2, 0, 1).contiguous().float().div_(255.0)


# ---------------------------------------------------------------------------------------------------------------------
# Disparities and errors
# ---------------------------------------------------------------------------------------------------------------------
def colorize_disparity(
    disp: ArrayLike,
    max_disp: float | None = None,
    valid: ArrayLike | None = None,
    colormap: str = "jet",
    min_disp: float = 0.0,
    zero_is_invalid: bool = False,
) -> np.ndarray:
    """Colour a disparity map with an OpenCV colormap; invalid pixels are black.

    Invalid = not finite, negative, ``False`` in ``valid``, or 0 when ``zero_is_invalid`` (ground-truth maps use 0 for
    "no ground truth"). Values are mapped linearly from ``min_disp`` to ``max_disp`` and clipped.

    Args:
        disp: ``(H,W)``, ``(1,H,W)`` or ``(H,W,1)`` disparities.
        max_disp: disparity of the top colour; default the largest valid value.
        valid: optional bool mask of the same spatial shape.
        colormap: an OpenCV colormap name (``"jet"``, ``"turbo"``, ``"magma"``, ``"viridis"``, ...) or ``"gray"``.
        min_disp: disparity of the bottom colour.
        zero_is_invalid: treat exact zeros as missing.

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "colorize_disparity"
    d = _as_map(disp, "disp", fn)
    ok = np.isfinite(d) & (d >= 0)
    if zero_is_invalid:
        ok &= d != 0
    mask = _as_mask(valid, d.shape, fn)
    if mask is not None:
        ok &= mask
    if max_disp is None:
        max_disp = float(d[ok].max()) if ok.any() else min_disp + 1.0
    if not np.isfinite(max_disp) or not np.isfinite(min_disp):
        raise ValueError(f"{fn}: `max_disp` and `min_disp` must be finite, got {max_disp} and {min_disp}")
    span = max_disp - min_disp if max_disp > min_disp else 1.0
    scaled = np.clip((np.where(ok, d, min_disp) - min_disp) / span, 0.0, 1.0)
    u8 = (scaled * 255.0 + 0.5).astype(np.uint8)
    if colormap == "gray":
        rgb = np.repeat(u8[..., None], 3, axis=2)
    else:
        rgb = cv2.applyColorMap(u8, _colormap_id(colormap))[..., ::-1].copy()
    rgb[~ok] = 0
    return rgb


def error_map(
    pred: ArrayLike,
    target: ArrayLike,
    valid: ArrayLike | None = None,
    threshold: float = 3.0,
    style: Literal["overlay", "kitti"] = "overlay",
    rel_threshold: float | None = None,
) -> np.ndarray:
    """Picture of disparity errors where ground truth exists; pixels without ground truth are black.

    * ``"overlay"``: green = correct, red = wrong. Wrong = hole (non-finite or negative prediction) or
      ``|pred - target| > threshold`` (and ``> rel_threshold * target`` when given, the KITTI 2015 rule).
    * ``"kitti"``: the devkit's log colour scale (:data:`KITTI_ERROR_COLORS`) of the normalised error
      ``|e| / threshold`` (or ``min(|e| / threshold, |e| / (rel_threshold * target))``); blue shades are below the
      threshold, orange to dark red above; holes take the darkest red.

    Args:
        pred: predicted disparity ``(H,W)``, ``(1,H,W)`` or ``(H,W,1)``.
        target: ground truth of the same shape; 0 or non-finite = none when ``valid`` is ``None``.
        valid: optional bool mask of the pixels with ground truth (combined with a finite target).
        threshold: outlier threshold in pixels.
        style: ``"overlay"`` or ``"kitti"``.
        rel_threshold: optional relative threshold (0.05 for KITTI 2015 D1).

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "error_map"
    p = _as_map(pred, "pred", fn)
    t = _as_map(target, "target", fn)
    check_same_shape(p, t, ("pred", "target"), fn)
    check_positive(threshold, "threshold", fn)
    if rel_threshold is not None and not rel_threshold > 0:
        raise InputError(f"{fn}: `rel_threshold` must be positive or None, got {rel_threshold}")
    mask = _as_mask(valid, p.shape, fn)
    has_gt = np.isfinite(t) & ((t > 0) if mask is None else mask)
    hole = ~np.isfinite(p) | (p < 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.where(hole, np.inf, np.abs(np.nan_to_num(p) - np.nan_to_num(t)))
        norm = err / threshold
        if rel_threshold is not None:
            norm = np.minimum(norm, err / (rel_threshold * np.abs(t)))
        norm = np.where(hole, np.inf, np.nan_to_num(norm, nan=np.inf))
    out = np.zeros((*p.shape, 3), dtype=np.uint8)
    if style == "overlay":
        wrong = norm > 1.0
        out[has_gt & ~wrong] = (0, 255, 0)
        out[has_gt & wrong] = (255, 0, 0)
    elif style == "kitti":
        for low, high, r, g, b in KITTI_ERROR_COLORS:
            out[has_gt & (norm >= low) & (norm < high)] = (r, g, b)
        out[has_gt & np.isinf(norm)] = KITTI_ERROR_COLORS[-1][2:]
    else:
        raise InputError(f"{fn}: `style` must be 'overlay' or 'kitti', got {style!r}")
    return out


# ---------------------------------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------------------------------
def _resize_to_width(img: np.ndarray, width: int) -> np.ndarray:
    h, w = img.shape[:2]
    if w == width:
        return img
    height = max(1, round(h * width / w))
    interp = cv2.INTER_AREA if width < w else cv2.INTER_NEAREST
    return cv2.resize(img, (width, height), interpolation=interp)


def _is_array(value: object) -> bool:
    """Whether ``value`` is a single array or tensor (checked where a list of images is expected)."""
    return isinstance(value, (np.ndarray, Tensor))


def make_stereo_grid(
    rows: Sequence[Sequence[ArrayLike]],
    gap: int = 4,
    tile_width: int | None = None,
    background: int = 255,
) -> np.ndarray:
    """Tile pictures row by row with a ``gap``-pixel border, every tile resized to one width (aspect kept).

    Args:
        rows: a list of rows, each a non-empty list of images: ``(H,W)``, ``(H,W,1)`` or ``(H,W,3)`` arrays in uint8
            (or float in ``[0, 1]``, or bool), or ``(C,H,W)`` tensors. Rows may have different lengths; short rows are
            padded with the background.
        gap: pixels between tiles (and rows).
        tile_width: common tile width; default the widest input.
        background: gray level of gaps and padding (white by default, so it differs from black invalid pixels).

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "make_stereo_grid"
    if _is_array(rows) or not rows:
        raise ValueError(f"{fn}: `rows` must be a non-empty list of lists of images")
    if gap < 0:
        raise ValueError(f"{fn}: `gap` must be >= 0, got {gap}")
    if not 0 <= background <= 255:
        raise ValueError(f"{fn}: `background` must be in [0, 255], got {background}")
    tiles: list[list[np.ndarray]] = []
    for r, row in enumerate(rows):
        if _is_array(row) or not row:
            raise ValueError(f"{fn}: row {r} of `rows` must be a non-empty list of images")
        tiles.append([_to_rgb_u8(img, f"rows[{r}][{c}]", fn) for c, img in enumerate(row)])
    width = tile_width if tile_width is not None else max(t.shape[1] for row in tiles for t in row)
    if width < 1:
        raise ValueError(f"{fn}: `tile_width` must be positive, got {width}")
    tiles = [[_resize_to_width(t, width) for t in row] for row in tiles]
    ncols = max(len(row) for row in tiles)
    row_heights = [max(t.shape[0] for t in row) for row in tiles]
    out_h = sum(row_heights) + gap * (len(tiles) - 1)
    out_w = ncols * width + gap * (ncols - 1)
    grid = np.full((out_h, out_w, 3), background, dtype=np.uint8)
    y = 0
    for row, height in zip(tiles, row_heights, strict=True):
        for c, t in enumerate(row):
            x = c * (width + gap)
            grid[y : y + t.shape[0], x : x + width] = t
        y += height + gap
    return grid


# ---------------------------------------------------------------------------------------------------------------------
# Curves
# ---------------------------------------------------------------------------------------------------------------------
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


def _fmt(v: float) -> str:
    return f"{v:.4g}" if abs(v) > 1e-12 else "0"


def _nice_step(span: float, num_ticks: int) -> float:
    """A 1, 2 or 5 times a power of ten step giving about ``num_ticks`` ticks over ``span``."""
    raw = span / max(1, num_ticks - 1)
    power = 10.0 ** np.floor(np.log10(raw))
    steps = [m * power for m in (1.0, 2.0, 5.0, 10.0)]
    return min(steps, key=lambda step: abs(span / step + 1 - num_ticks))


def _axis(lo: float, hi: float, num_ticks: int, expand: bool) -> tuple[float, float, np.ndarray]:
    """Axis limits and tick values; ``expand`` widens data limits to the enclosing ticks."""
    if hi <= lo:
        pad = abs(lo) * 0.05 if lo != 0 else 0.5
        lo, hi = lo - pad, hi + pad
    step = _nice_step(hi - lo, num_ticks)
    if expand:
        lo, hi = np.floor(lo / step + 1e-9) * step, np.ceil(hi / step - 1e-9) * step
    first = np.ceil(lo / step - 1e-9) * step
    ticks = first + step * np.arange(int(np.floor((hi - first) / step + 1e-9)) + 1)
    return float(lo), float(hi), ticks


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
