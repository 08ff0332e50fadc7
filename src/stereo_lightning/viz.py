"""Pictures of disparities, errors and curves: pure functions returning ``(H, W, 3)`` uint8 RGB arrays.

Inputs are NumPy arrays or torch tensors (any device; they are copied to the host). A disparity map may be ``(H, W)``,
``(1, H, W)`` or ``(H, W, 1)``. Everything is drawn with OpenCV, so there is no plotting dependency;
:func:`to_chw_float` converts a picture for ``SummaryWriter.add_image``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
    "annotated_disparity",
    "colorbar",
    "colorize_disparity",
    "disparity_comparison",
    "error_legend",
    "error_map",
    "error_rate",
    "font_scale",
    "make_stereo_grid",
    "plot_curve",
    "stack_pictures",
    "text_band",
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


def _normalised_errors(pred: ArrayLike, target: ArrayLike, valid: ArrayLike | None, threshold: float,
                       rel_threshold: float | None, fn: str) -> tuple[np.ndarray, np.ndarray]:
    """``(has_gt, norm)``: where ground truth exists, and the error over the threshold (``inf`` for a hole)."""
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
    return has_gt, norm


def error_rate(
    pred: ArrayLike,
    target: ArrayLike,
    valid: ArrayLike | None = None,
    threshold: float = 3.0,
    rel_threshold: float | None = None,
) -> float:
    """Percentage of the ground-truth pixels that :func:`error_map` paints red (wrong), ``nan`` without any.

    Args:
        pred: predicted disparity.
        target: ground truth (0 or non-finite = none when ``valid`` is ``None``).
        valid: optional bool mask of the pixels with ground truth.
        threshold: outlier threshold in pixels (bad-``threshold``).
        rel_threshold: optional relative threshold, as in :func:`error_map`.
    """
    has_gt, norm = _normalised_errors(pred, target, valid, threshold, rel_threshold, "error_rate")
    count = int(has_gt.sum())
    return 100.0 * float((norm[has_gt] > 1.0).sum()) / count if count else float("nan")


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
    has_gt, norm = _normalised_errors(pred, target, valid, threshold, rel_threshold, fn)
    out = np.zeros((*norm.shape, 3), dtype=np.uint8)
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
    titles: Sequence[Sequence[str | None]] | None = None,
) -> np.ndarray:
    """Tile pictures row by row with a ``gap``-pixel border, every tile resized to one width (aspect kept).

    Args:
        rows: a list of rows, each a non-empty list of images: ``(H,W)``, ``(H,W,1)`` or ``(H,W,3)`` arrays in uint8
            (or float in ``[0, 1]``, or bool), or ``(C,H,W)`` tensors. Rows may have different lengths; short rows are
            padded with the background.
        gap: pixels between tiles (and rows).
        tile_width: common tile width; default the widest input.
        background: gray level of gaps and padding (white by default, so it differs from black invalid pixels).
        titles: optional column titles, laid out as ``rows`` (a row may be shorter; ``None`` or ``""`` is no title):
            each row with a title gets a band above its tiles, the text centred over its tile in a size that follows
            the tile width (:func:`font_scale`), shrunk to fit.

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
    if titles is not None:
        if _is_array(titles) or isinstance(titles, str) or len(titles) > len(tiles):
            raise InputError(f"{fn}: `titles` must be a list of rows of titles, at most one row per row of `rows`")
        for r, names in enumerate(titles):
            if isinstance(names, str) or len(names) > len(tiles[r]):
                raise InputError(f"{fn}: row {r} of `titles` must be a list of at most {len(tiles[r])} titles")
            if any(names):
                labels = [*names, *[""] * (len(tiles[r]) - len(names))]
                tiles[r] = [np.concatenate([text_band(name or "", width, background=background), t])
                            for name, t in zip(labels, tiles[r], strict=True)]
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
# Titles, colour bars and legends
# ---------------------------------------------------------------------------------------------------------------------
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_INK = (0, 0, 0)


def font_scale(width: int) -> float:
    """OpenCV font scale of the titles and labels over a tile ``width`` pixels wide (text ~3.5 % of the width).

    At least 0.4 (9-pixel letters, the smallest that stay readable at 1:1) and at most 2: a 640-pixel tile gets
    about 22-pixel letters, which stay readable when a five-tile picture is shown scaled to a screen's width.
    """
    return float(np.clip(width / 640.0, 0.4, 2.0))


def _thickness(scale: float) -> int:
    return max(1, round(scale * 1.6))


def _fit_scale(text: str, width: int, scale: float) -> float:
    """``scale`` shrunk (down to 0.3) until ``text`` fits in ``width`` pixels."""
    while scale > 0.3 and cv2.getTextSize(text, _FONT, scale, _thickness(scale))[0][0] > width:
        scale *= 0.9
    return scale


def _line_height(scale: float) -> tuple[int, int]:
    """Height of a text line (capitals and descenders) and its baseline offset at ``scale``."""
    (_, th), base = cv2.getTextSize("Ag", _FONT, scale, _thickness(scale))
    return th, base


def _put_text(img: np.ndarray, text: str, x: int, y: int, scale: float, colour: tuple[int, int, int] = _INK) -> None:
    cv2.putText(img, text, (x, y), _FONT, scale, colour, _thickness(scale), cv2.LINE_AA)


def text_band(text: str, width: int, scale: float | None = None, background: int = 255) -> np.ndarray:
    """A ``width``-pixel band with ``text`` centred in it (shrunk to fit), black on ``background``.

    The band's height depends on the scale only (not on the text), so bands of one row line up.

    Args:
        text: the text (ASCII: OpenCV's Hershey fonts have no other glyphs).
        width: the band width.
        scale: the font scale (default :func:`font_scale` of ``width``).
        background: gray level of the band.

    Returns:
        ``(h, width, 3)`` uint8 RGB.
    """
    if width < 1:
        raise InputError(f"text_band: `width` must be positive, got {width}")
    scale = font_scale(width) if scale is None else scale
    th, base = _line_height(scale)
    pad = max(2, round(4 * scale))
    band = np.full((th + base + 2 * pad, width, 3), background, dtype=np.uint8)
    if text:
        fitted = _fit_scale(text, width - 4, scale)
        tw = cv2.getTextSize(text, _FONT, fitted, _thickness(fitted))[0][0]
        _put_text(band, text, max(2, (width - tw) // 2), pad + th, fitted)
    return band


def colorbar(
    width: int,
    max_disp: float,
    min_disp: float = 0.0,
    colormap: str = "jet",
    label: str = "disparity (px)",
    scale: float | None = None,
    num_ticks: int = 5,
) -> np.ndarray:
    """A horizontal colour bar of :func:`colorize_disparity`'s mapping, with ticks and the range in pixels.

    The bar runs from ``min_disp`` (left) to ``max_disp`` (right) with the colours :func:`colorize_disparity` gives
    them; round-number ticks are labelled, the two ends always. The label under the ticks ends with "black: none"
    (the colour of invalid pixels).

    Args:
        width: the picture width (the bar leaves a margin for the end labels).
        max_disp: the disparity of the top colour.
        min_disp: the disparity of the bottom colour.
        colormap: as :func:`colorize_disparity`.
        label: the text under the ticks.
        scale: the font scale (default :func:`font_scale` of ``width``).
        num_ticks: about how many ticks.

    Returns:
        ``(h, width, 3)`` uint8 RGB on white.
    """
    fn = "colorbar"
    if width < 16:
        raise InputError(f"{fn}: `width` must be at least 16, got {width}")
    if not (np.isfinite(min_disp) and np.isfinite(max_disp)) or max_disp <= min_disp:
        raise InputError(f"{fn}: need finite min_disp < max_disp, got {min_disp} and {max_disp}")
    scale = font_scale(width) if scale is None else scale
    th, base = _line_height(scale)
    margin = max(cv2.getTextSize(_fmt(v), _FONT, scale, _thickness(scale))[0][0] for v in (min_disp, max_disp))
    margin = min(margin // 2 + 4, width // 4)
    x0, x1 = margin, width - margin
    bar_h, tick = max(8, 2 * th), max(3, th // 2)
    pad = max(2, round(4 * scale))
    caption = f"{label}; black: none" if label else "black: none"
    caption_scale = _fit_scale(caption, width - 4, scale)
    height = pad + bar_h + tick + 2 * (th + base + pad)
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    values = np.linspace(min_disp, max_disp, x1 - x0)
    img[pad : pad + bar_h, x0:x1] = colorize_disparity(values[None, :], max_disp=max_disp, min_disp=min_disp,
                                                       colormap=colormap)
    cv2.rectangle(img, (x0 - 1, pad - 1), (x1, pad + bar_h), _INK, 1)
    _, _, ticks = _axis(min_disp, max_disp, num_ticks, expand=False)
    labelled: list[tuple[int, int]] = []  # (left, right) extents of the labels drawn
    for value in [min_disp, max_disp, *ticks]:  # the ends first: interior ticks give way to them
        px = x0 + round((value - min_disp) / (max_disp - min_disp) * (x1 - x0 - 1))
        text = _fmt(float(value))
        tw = cv2.getTextSize(text, _FONT, scale, _thickness(scale))[0][0]
        left = int(np.clip(px - tw // 2, 0, width - tw))
        if any(left < r + th and left + tw > lo - th for lo, r in labelled):  # a letter's height apart
            continue
        labelled.append((left, left + tw))
        cv2.line(img, (px, pad + bar_h), (px, pad + bar_h + tick), _INK, 1)
        _put_text(img, text, left, pad + bar_h + tick + pad + th, scale)
    cw = cv2.getTextSize(caption, _FONT, caption_scale, _thickness(caption_scale))[0][0]
    _put_text(img, caption, max(2, (width - cw) // 2), height - pad - base, caption_scale)
    return img


def _swatch_rows(entries: Sequence[tuple[tuple[int, int, int], str]], width: int, scale: float) -> np.ndarray:
    """Colour swatches with their text, as many per line as fit in ``width``."""
    th, base = _line_height(scale)
    pad = max(2, round(4 * scale))
    size = th + base
    items = [(colour, text, size + pad + cv2.getTextSize(text, _FONT, scale, _thickness(scale))[0][0])
             for colour, text in entries]
    lines: list[list[tuple[tuple[int, int, int], str, int]]] = [[]]
    used = pad
    for item in items:
        if lines[-1] and used + item[2] > width:
            lines.append([])
            used = pad
        lines[-1].append(item)
        used += item[2] + 3 * pad
    img = np.full((len(lines) * (size + pad) + pad, width, 3), 255, dtype=np.uint8)
    for row, line in enumerate(lines):
        y, x = pad + row * (size + pad), pad
        for colour, text, extent in line:
            cv2.rectangle(img, (x, y), (x + size - 1, y + size - 1), colour, -1)
            cv2.rectangle(img, (x, y), (x + size - 1, y + size - 1), (128, 128, 128), 1)
            _put_text(img, text, x + size + pad, y + th, scale)
            x += extent + 3 * pad
    return img


def error_legend(
    width: int,
    threshold: float = 3.0,
    style: Literal["overlay", "kitti"] = "overlay",
    rel_threshold: float | None = None,
    scale: float | None = None,
) -> np.ndarray:
    """What the colours of :func:`error_map` mean, as a legend ``width`` pixels wide.

    ``"overlay"``: green "error <= t px", red "error > t px or none" (a hole), black "no ground truth". ``"kitti"``:
    the devkit's ten colours with the error range of each, in pixels (``t`` times 1/16 ... 16), and black.

    Args:
        width: the picture width; the entries wrap onto more lines when they do not fit.
        threshold: the error map's threshold ``t`` in pixels.
        style: the error map's style.
        rel_threshold: the error map's relative threshold, named in the text when given.
        scale: the font scale (default :func:`font_scale` of ``width``).

    Returns:
        ``(h, width, 3)`` uint8 RGB on white.
    """
    fn = "error_legend"
    check_positive(threshold, "threshold", fn)
    if width < 16:
        raise InputError(f"{fn}: `width` must be at least 16, got {width}")
    scale = font_scale(width) if scale is None else scale
    t = _fmt(threshold)
    rel = f" and {100 * rel_threshold:g} %" if rel_threshold is not None else ""
    if style == "overlay":
        entries = [((0, 255, 0), f"error <= {t} px{rel}"), ((255, 0, 0), f"error > {t} px{rel} or none"),
                   ((0, 0, 0), "no ground truth")]
    elif style == "kitti":
        entries = []
        for low, high, r, g, b in KITTI_ERROR_COLORS:
            span = f">= {_fmt(low * threshold)}" if not np.isfinite(high) else \
                f"{_fmt(low * threshold)}-{_fmt(high * threshold)}"
            entries.append(((r, g, b), span))
        entries[-1] = (entries[-1][0], f"{entries[-1][1]} or none")
        entries.append(((0, 0, 0), "no ground truth"))
        header = text_band(f"error in px (outlier above {t} px{rel} of the disparity)" if rel else
                           f"error in px (outlier above {t} px)", width, scale=scale)
        return stack_pictures([header, _swatch_rows(entries, width, scale)], gap=0)
    else:
        raise InputError(f"{fn}: `style` must be 'overlay' or 'kitti', got {style!r}")
    return _swatch_rows(entries, width, scale)


def stack_pictures(pictures: Sequence[ArrayLike], gap: int = 4, background: int = 255) -> np.ndarray:
    """Pictures one under the other, left-aligned, ``gap`` pixels apart, padded to the widest (no resizing).

    Args:
        pictures: images as :func:`make_stereo_grid` takes them.
        gap: pixels between pictures.
        background: gray level of the gaps and the padding.

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "stack_pictures"
    if _is_array(pictures) or not pictures:
        raise InputError(f"{fn}: `pictures` must be a non-empty list of images")
    parts = [_to_rgb_u8(p, f"pictures[{i}]", fn) for i, p in enumerate(pictures)]
    width = max(p.shape[1] for p in parts)
    height = sum(p.shape[0] for p in parts) + gap * (len(parts) - 1)
    out = np.full((height, width, 3), background, dtype=np.uint8)
    y = 0
    for part in parts:
        out[y : y + part.shape[0], : part.shape[1]] = part
        y += part.shape[0] + gap
    return out


def annotated_disparity(
    disp: ArrayLike,
    max_disp: float | None = None,
    valid: ArrayLike | None = None,
    colormap: str = "jet",
    title: str = "",
    min_disp: float = 0.0,
    min_width: int = 320,
) -> np.ndarray:
    """:func:`colorize_disparity` with a caption and a colour bar underneath.

    The map keeps the image's pixel coordinates (its pixel ``(x, y)`` is the picture's ``(x, y)``); the caption
    (``title``) and the :func:`colorbar` of ``min_disp`` ... ``max_disp`` follow below it, at least ``min_width``
    pixels wide so that they stay readable under a small map (the picture is then wider than the map).

    Args:
        disp: as :func:`colorize_disparity`.
        max_disp: as :func:`colorize_disparity` (default the largest valid value, shown on the bar).
        valid: as :func:`colorize_disparity`.
        colormap: as :func:`colorize_disparity`.
        title: the caption (e.g. the pair id), none when empty.
        min_disp: as :func:`colorize_disparity`.
        min_width: the least width of the caption and the bar.

    Returns:
        ``(H + h, max(W, min_width), 3)`` uint8 RGB.
    """
    d = _as_map(disp, "disp", "annotated_disparity")
    if max_disp is None:
        ok = np.isfinite(d) & (d >= 0)
        max_disp = float(d[ok].max()) if ok.any() else min_disp + 1.0
    top = max(float(max_disp), min_disp + 1e-6)
    picture = colorize_disparity(d, max_disp=top, valid=valid, colormap=colormap, min_disp=min_disp)
    width = max(picture.shape[1], min_width)
    scale = font_scale(min(width, 720))  # one map: the text need not grow with a wide image
    footer = [text_band(title, width, scale=scale)] if title else []
    footer.append(colorbar(width, top, min_disp, colormap=colormap, scale=scale))
    return stack_pictures([picture, *footer], gap=0)


def disparity_comparison(
    maps: Mapping[str, ArrayLike],
    target: ArrayLike | None = None,
    valid: ArrayLike | None = None,
    left: ArrayLike | None = None,
    max_disp: float | None = None,
    threshold: float = 3.0,
    rates: Mapping[str, float] | None = None,
    colormap: str = "jet",
    gap: int = 4,
    min_tile_width: int = 240,
) -> np.ndarray:
    """The labelled picture of one pair: left | ground truth | each method, their error maps, a colour bar, a legend.

    Top row: ``left`` (when given), the ground truth (when given) and each map of ``maps``, titled "left", "ground
    truth" and "<name>  bad-<t> <rate> %" (``rates[name]``, else :func:`error_rate`). With ground truth a second row
    holds, under each method, its :func:`error_map` (titled "<name> errors") and, under the first columns, the
    :func:`colorbar` of ``0 ... max_disp`` and the :func:`error_legend`; without it the colour bar goes under the
    row. Every disparity is coloured on the same scale.

    Args:
        maps: method name -> disparity map, in column order (at least one).
        target: the ground truth (0 or non-finite = none when ``valid`` is ``None``).
        valid: optional bool mask of the pixels with ground truth.
        left: the left image (uint8, or float in ``[0, 1]``; ``(H,W)``, ``(H,W,C)`` or a ``(C,H,W)`` tensor).
        max_disp: the disparity of the top colour (default the largest valid value of the maps and the target).
        threshold: the error threshold in pixels (bad-``threshold``).
        rates: the bad-``threshold`` percentages to print per method (e.g. those of a results table).
        colormap: as :func:`colorize_disparity`.
        gap: pixels between tiles.
        min_tile_width: tiles narrower than this are enlarged (nearest neighbour) so that the titles and the
            legend stay readable.

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "disparity_comparison"
    if not maps:
        raise InputError(f"{fn}: `maps` must name at least one disparity map")
    arrays = {name: _as_map(d, f"maps[{name!r}]", fn) for name, d in maps.items()}
    truth = None if target is None else _as_map(target, "target", fn)
    if max_disp is None:
        pool = [*arrays.values(), *([] if truth is None else [truth])]
        finite = [float(a[np.isfinite(a) & (a >= 0)].max()) for a in pool if (np.isfinite(a) & (a >= 0)).any()]
        max_disp = max(finite) if finite else 1.0
    max_disp = max(float(max_disp), 1e-6)
    top: list[ArrayLike] = []
    titles: list[str | None] = []
    if left is not None:
        top.append(left)
        titles.append("left")
    if truth is not None:
        top.append(colorize_disparity(truth, max_disp=max_disp, valid=valid, colormap=colormap,
                                      zero_is_invalid=valid is None))
        titles.append("ground truth")
    for name, d in arrays.items():
        top.append(colorize_disparity(d, max_disp=max_disp, colormap=colormap))
        if truth is None:
            titles.append(name)
            continue
        rate = rates[name] if rates is not None and name in rates else error_rate(d, truth, valid, threshold)
        titles.append(f"{name}  bad-{_fmt(threshold)} {rate:.2f} %")
    width = max(min_tile_width, *(_to_rgb_u8(t, "tile", fn).shape[1] for t in top))
    bar = colorbar(width, max_disp, colormap=colormap)
    if truth is None:
        return stack_pictures([make_stereo_grid([top], gap=gap, tile_width=width, titles=[titles]), bar], gap=gap)
    legend = error_legend(width, threshold)
    keys = len(top) - len(arrays)  # the columns before the methods: left and / or the ground truth
    under = [bar, legend] if keys == 2 else [stack_pictures([bar, legend], gap=gap)]
    errors = [error_map(d, truth, valid, threshold=threshold) for d in arrays.values()]
    bottom_titles: list[str | None] = [None] * keys + [f"{name} errors" for name in arrays]
    return make_stereo_grid([top, [*under, *errors]], gap=gap, tile_width=width, titles=[titles, bottom_titles])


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
