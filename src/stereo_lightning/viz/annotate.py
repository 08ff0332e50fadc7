"""Annotated pictures: tiled grids with titles, colour bars, error legends and the composites built of them.

Part of :mod:`stereo_lightning.viz` (which re-exports every name). Text grows with the tile width
(:func:`font_scale`) and is drawn with OpenCV's Hershey font.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import cv2
import numpy as np
from torch import Tensor

from stereo_lightning.checks import check_positive
from stereo_lightning.errors import InputError
from stereo_lightning.viz.maps import (
    KITTI_ERROR_COLORS,
    ArrayLike,
    _as_map,
    _to_rgb_u8,
    colorize_disparity,
    error_map,
    error_rate,
)

__all__ = [
    "annotated_disparity",
    "colorbar",
    "disparity_comparison",
    "error_legend",
    "font_scale",
    "make_stereo_grid",
    "stack_pictures",
    "text_band",
]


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
